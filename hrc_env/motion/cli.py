"""Commands this package adds to ``chico-hrc`` (see ``hrc_env/cli.py``): ``data inspect``."""

from __future__ import annotations

import argparse
import json


def register(groups) -> None:
    """Add this package's commands to the ``chico-hrc`` parser groups."""
    parser = groups["data"].add_parser(
        "inspect",
        help="validate motion files and print frames, coverage, bone lengths, wrist speeds",
        description="Load every motion PATH names (a .pkl/.bvh/.csv file, a CHICO root, a "
                    "folder, a glob or a spec such as chico:ROOT/S02/hammer) and summarise it. "
                    "Exits 1 if any file fails to load or holds an implausible body (bones, "
                    "size or speeds outside human ranges) or a clip too short for the env.",
    )
    parser.add_argument("path", help="file, folder, glob or motion spec")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead")
    parser.set_defaults(func=inspect_command)


def _fmt(value: float | None, spec: str = ".3f") -> str:
    return "-" if value is None else format(value, spec)


def format_report(report) -> str:
    """Human-readable lines for one :class:`~hrc_env.motion.inspect.MotionReport`."""
    src = f" (source {report.source_fps:g} fps)" if report.source_fps else ""
    took = f", loaded in {1e3 * report.load_seconds:.0f} ms" if report.load_seconds else ""
    lines = [
        report.spec,
        f"  frames {report.frames}, {report.duration:.2f} s at {report.fps:g} fps{src}{took}"
        + (", with robot points" if report.has_robot else ""),
        "  coverage " + " ".join(f"{n} {c:.2f}" for n, c in report.joint_coverage.items()),
        "  bones m (mean/std) " + " ".join(
            f"{b.name} {_fmt(b.mean)}/{_fmt(b.std)}" for b in report.bones),
    ]
    rel = report.max_bone_relative_std
    lines.append(f"  largest bone std/mean {_fmt(rel, '.3f')}")
    w = report.wrist_speed
    lines.append("  wrist speed m/s " + ("-" if w is None else
                                        f"p50 {w.p50:.2f} p99 {w.p99:.2f} max {w.max:.2f}"))
    r = report.wrist_to_robot_base
    lines.append("  wrist to robot base m " + ("-" if r is None else
                                              f"min {r.min:.2f} p5 {r.p5:.2f} p50 {r.p50:.2f}"))
    from hrc_env.motion.inspect import SPEED_WINDOW_S

    lines.append(f"  body extent m {_fmt(report.body_extent, '.2f')}; fastest joint over "
                 f"{SPEED_WINDOW_S:g} s m/s {_fmt(report.max_sustained_speed, '.2f')}")
    if report.synthetic_joints or report.long_gaps:
        lines.append(f"  synthetic joints {', '.join(report.synthetic_joints) or '-'}; "
                     f"long gaps {report.long_gaps}")
    lines += [f"  ERROR {p}" for p in report.problems]
    return "\n".join(lines)


def inspect_command(args: argparse.Namespace) -> int:
    from hrc_env.motion.inspect import inspect_path

    result = inspect_path(args.path)
    if args.json:
        print(json.dumps(result.as_dict(), indent=1))
    else:
        for report in result.reports:
            print(format_report(report))
        for spec, message in result.errors:
            print(f"{spec}\n  ERROR {message}")
        print(f"{len(result.reports)} motions, {result.total_duration:.1f} s, "
              f"{result.error_count} errors")
    return 0 if result.ok else 1
