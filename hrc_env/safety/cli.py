"""Commands this package adds to ``chico-hrc`` (see ``hrc_env/cli.py``): ``eval collisions``."""

from __future__ import annotations

import argparse
import sys

from hrc_env.errors import ConfigError


def register(groups) -> None:
    """Add this package's commands to the ``chico-hrc`` parser groups."""
    from hrc_env.safety.evaluate import DEFAULT_DATA, FORECASTERS, CollisionEvalConfig

    defaults = CollisionEvalConfig()
    parser = groups["eval"].add_parser(
        "collisions",
        help="collision-detection benchmark (paper Table 4): precision, recall, F1 per "
             "forecaster and source",
        description="Windows of 10 observed + 25 future frames (stride 10); a window is positive "
                    "when a limb comes within the threshold of the robot in the true future, "
                    "predicted positive when the forecast does. The robot is the scripted cycle "
                    "at full speed, or the recorded chain for CHICO files (from a folder, only "
                    "*_CRASH recordings are used).",
    )
    parser.add_argument("--data", nargs="+", default=list(DEFAULT_DATA), metavar="SPEC",
                        help="motion specs, files, folders or globs (default: every procedural "
                             "action, operators 100 and 101, unseen in forecaster training)")
    parser.add_argument("--json", metavar="OUT", help="write {\"results\": [...]} here")
    parser.add_argument("--forecasters", nargs="+", choices=FORECASTERS, metavar="NAME",
                        help=f"subset of {', '.join(FORECASTERS)} (default: all; learnt ones "
                             "without weights are skipped)")
    parser.add_argument("--checkpoint", action="append", default=[], metavar="[NAME=]PATH",
                        help="weights of a learnt forecaster (a bare PATH is for sesgcn; "
                             "default sesgcn: the shipped student); repeatable")
    parser.add_argument("--limit", type=int, default=None, metavar="N",
                        help="at most N windows per motion, evenly spread (quick runs)")
    parser.add_argument("--threshold", type=float, default=defaults.threshold,
                        help=f"collision distance, m (default {defaults.threshold})")
    parser.add_argument("--margin-rate", type=float, default=defaults.margin_rate,
                        metavar="M_PER_S",
                        help="detector margin per second of look-ahead (default 0: the paper's "
                             "fixed threshold)")
    parser.add_argument("--stride", type=int, default=defaults.stride,
                        help=f"frames between windows (default {defaults.stride})")
    parser.add_argument("--geometry", choices=("chico", "robot"), default=defaults.geometry,
                        help="capsules of the scripted robot (default: chico, the paper's 8 cm)")
    parser.add_argument("--split", choices=("train", "val", "test"), default=None,
                        help="keep only clips of this role in the forecaster's split (CHICO "
                             "subjects, held-out recorded clips); default: every clip")
    parser.set_defaults(func=collisions_command)

    bench = groups["bench"].add_parser(
        "detector",
        help="per-call time of the forecast collision detector (JSON lines, microseconds)",
        description="Times ForecastCollisionDetector.detect (forward kinematics of 25 planned "
                    "configurations included) and detect_capsules on the window of a procedural "
                    "clip that comes closest to the scripted robot. Run it on an idle core.",
    )
    bench.add_argument("--geometry", nargs="+", choices=("robot", "chico"),
                       default=["robot", "chico"],
                       help="robot capsule presets to time (default: both)")
    bench.add_argument("--repeats", type=int, default=2000,
                       help="calls per timing block (default 2000)")
    bench.add_argument("--blocks", type=int, default=5,
                       help="timing blocks, the median is reported (default 5)")
    bench.set_defaults(func=bench_detector_command)


def parse_checkpoints(items: list[str]) -> dict[str, str]:
    """``["PATH", "sts=PATH2"]`` -> ``{"sesgcn": "PATH", "sts": "PATH2"}``."""
    from hrc_env.safety.evaluate import LEARNT

    out: dict[str, str] = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep:
            name, path = "sesgcn", item
        if name not in LEARNT:
            raise ConfigError(f"--checkpoint {item!r}: {name!r} is not a learnt forecaster; "
                              f"valid: {', '.join(LEARNT)}")
        out[name] = path
    return out


def collisions_command(args: argparse.Namespace) -> int:
    from hrc_env.safety.evaluate import (
        CollisionEvalConfig,
        evaluate_collisions,
        format_table,
        write_json,
    )

    config = CollisionEvalConfig(threshold=args.threshold, margin_rate=args.margin_rate,
                                 stride=args.stride,
                                 geometry=args.geometry, limit=args.limit, split=args.split)
    scores = evaluate_collisions(
        args.data, args.forecasters, config, parse_checkpoints(args.checkpoint),
        log=lambda message: print(message, file=sys.stderr),
    )
    print(format_table(scores))
    if args.json:
        print(f"wrote {write_json(scores, args.json)}")
    return 0


def bench_detector_command(args: argparse.Namespace) -> int:
    import json

    from hrc_env.safety.evaluate import detector_timings

    if args.repeats < 1 or args.blocks < 1:
        raise ConfigError(f"--repeats and --blocks must be >= 1, got {args.repeats}, "
                          f"{args.blocks}")
    for geometry in args.geometry:
        print(json.dumps({"bench": "detector", **detector_timings(geometry, args.repeats,
                                                                   args.blocks)}))
    return 0
