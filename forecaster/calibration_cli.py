"""``chico-hrc forecaster calibrate`` and ``chico-hrc eval coverage`` (see
:mod:`forecaster.calibration`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from forecaster.calibration import (
    DEFAULT_ALPHA,
    DEFAULT_ALPHAS,
    DEFAULT_GROUPING,
    DEFAULT_STRIDE,
    GROUPINGS,
    SCALE_KINDS,
    SCALE_REDUCE,
    CalibrationError,
    Scale,
)


def _alpha(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1), got {text!r}") from None
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"alpha must be in (0, 1), got {value}")
    return value


def _strides(args) -> dict[str, int]:
    stride = dict(DEFAULT_STRIDE)
    if args.stride is not None:
        if args.stride < 1:
            raise CalibrationError(f"--stride must be >= 1, got {args.stride}")
        stride["default"] = args.stride
    for item in args.source_stride or []:
        source, sep, value = item.partition("=")
        if not sep or not value.isdigit() or int(value) < 1:
            raise CalibrationError(f"--source-stride wants SOURCE=N with N >= 1, got {item!r}")
        stride[source] = int(value)
    return stride


def _select(specs: list[str], keep: tuple[str, ...], log) -> list[str]:
    """Clips whose :func:`forecaster.calibration.data_role` is in ``keep`` (dropped counted)."""
    from forecaster.calibration import data_role

    roles = [data_role(s) for s in specs]
    out = [s for s, r in zip(specs, roles, strict=True) if r in keep]
    dropped = {r: roles.count(r) for r in ("train", "val", "test") if r not in keep}
    dropped = {r: n for r, n in dropped.items() if n}
    if dropped:
        log("left out " + ", ".join(f"{n} {r}-split clip(s)" for r, n in dropped.items()))
    return out


def _scale(args) -> Scale | None:
    """The observed scale of ``--scale`` (None for ``none``)."""
    if args.scale == "none":
        return None
    try:
        return Scale(args.scale, args.scale_reduce, args.scale_floor, args.scale_frames)
    except CalibrationError as exc:
        raise CalibrationError(str(exc).replace("calibration <Scale>: field 'scale.",
                                                "option '--scale-", 1)) from None


def _sensor(args) -> dict[str, float] | None:
    """``--sensor FIELD=VALUE...`` of ``calibrate`` / ``eval coverage`` (None when not given);
    it needs ``--clearance`` (only the rollouts see the operator through it)."""
    if not args.sensor:
        return None
    if not args.clearance:
        raise CalibrationError("--sensor applies to the clearance rollouts; add --clearance")
    return sensor_fields(args.sensor)


def sensor_fields(items: list[str]) -> dict[str, float]:
    """``--sensor FIELD=VALUE...`` as checked :class:`hrc_env.sensor.SensorConfig` fields.
    Latency is refused: the shield compensates it (``ShieldConfig.latency_s``), so forecasts
    and margins count look-ahead from the sensor's newest frame."""
    from hrc_env.config import as_config
    from hrc_env.errors import ConfigError
    from hrc_env.sensor import SensorConfig

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        try:
            out[key] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            raise CalibrationError(f"--sensor wants FIELD=NUMBER, got {item!r}")
    try:
        as_config(SensorConfig, out, "--sensor")
    except ConfigError as exc:
        raise CalibrationError(str(exc)) from None
    if out.get("latency_s"):
        raise CalibrationError("--sensor latency_s: the margins count look-ahead from the "
                               "sensor's newest frame; tell the shield the latency instead "
                               "(ShieldConfig(latency_s=...), forecast_yield:latency_s=...), "
                               "which reads forecast and margins that much further ahead")
    return out


def _log(message: str) -> None:
    import sys

    print(message, file=sys.stderr)


def calibrate_command(args: argparse.Namespace) -> int:
    from forecaster.calibration import (
        calibrate,
        calibration_path,
        checkpoint_file,
        expand_data,
        file_sha256,
        load_windows,
        resolve_forecaster,
    )

    out = Path(args.out) if args.out else calibration_path(args.checkpoint)
    if out is None or (not args.out and not str(args.checkpoint).endswith(".pt")):
        raise CalibrationError("--out FILE.json is needed for a forecaster name (a checkpoint "
                               "X.pt writes X.calibration.json beside it by default)")
    if out.exists() and not args.overwrite:  # fail before the long part
        raise CalibrationError(f"{str(out)!r} exists; pass --overwrite to replace it")
    scale = _scale(args)
    sensor = _sensor(args)
    keep = ("val", "train") if args.allow_train else ("val",)
    specs = _select(expand_data(args.data), keep, _log)
    if not specs:
        raise CalibrationError(f"no validation-split clips among {args.data} (recorded clips of "
                               "forecaster.data.RECORDED_VALIDATION, operators:validation:N)")
    model, label = resolve_forecaster(args.checkpoint)
    windows = load_windows(specs, _strides(args), progress=not args.no_progress)
    ckpt = checkpoint_file(args.checkpoint)
    cal = calibrate(model, windows, args.alpha, args.groups, forecaster_name=label,
                    progress=not args.no_progress, joint=not args.per_group,
                    checkpoint_sha256=file_sha256(ckpt) if ckpt is not None else "",
                    scale=scale)
    if args.clearance:
        import dataclasses

        from forecaster import clearance

        scores = clearance.rollout_scores(model, specs, args.clearance_stride,
                                          progress=not args.no_progress, sensor=sensor,
                                          lost_frames=args.lost_frames)
        cal = dataclasses.replace(
            cal, clearance_m=clearance.clearance_radii(scores, cal.alphas, args.clearance_near),
            clearance_near_m=args.clearance_near, clearance_sensor=sensor)
    cal.save(out, overwrite=args.overwrite)
    counts: dict[str, int] = {}
    for c in windows.clip:
        source = windows.clips[c].source
        counts[source] = counts.get(source, 0) + 1
    radii = {g: {f"{s:g} s": round(cal.group_radius(g, a, s), 4) for s in (0.4, 1.0)}
             for a in cal.alphas if abs(a - DEFAULT_ALPHA) < 1e-9 for g in cal.groups}
    if scale is not None:
        from forecaster.calibration import predict_batched

        a = min(cal.alphas, key=lambda x: abs(x - DEFAULT_ALPHA))
        size = cal.adaptive_margins(a, windows.past, predict_batched(model, windows.past)).max(-1)
        ks = [int(round(s / cal.dt)) - 1 for s in (0.4, 1.0)]
        radii["adaptive (whole body, median / p90 over windows)"] = {
            f"{(k + 1) * cal.dt:g} s": [round(float(np.median(size[:, k])), 4),
                                        round(float(np.percentile(size[:, k], 90)), 4)]
            for k in ks}
    if cal.clearance_m is not None:
        k = [int(round(x / cal.dt)) - 1 for x in (0.4, 1.0)]
        radii["clearance"] = {f"{(i + 1) * cal.dt:g} s": round(float(
            cal.clearance_m[cal.alpha_index(a), i]), 4) for i in k
            for a in cal.alphas if abs(a - DEFAULT_ALPHA) < 1e-9}
    print(json.dumps({"out": str(out), "forecaster": label, "windows": cal.n_windows,
                      "clips": len(windows.clips), "windows_per_source": counts,
                      "alphas": list(cal.alphas),
                      f"radii_m_at_alpha_{DEFAULT_ALPHA:g}": radii or None}
                     | ({"clearance_sensor": cal.clearance_sensor} if cal.clearance_sensor else {}),
                     indent=2))
    return 0


def coverage_command(args: argparse.Namespace) -> int:
    from forecaster.calibration import (
        calibration_path,
        coverage,
        expand_data,
        format_coverage,
        leave_one_clip_out,
        load,
        load_windows,
        resolve_forecaster,
    )

    cal_path = Path(args.calibration) if args.calibration else calibration_path(args.checkpoint)
    if cal_path is None:
        raise CalibrationError(f"no calibration file known for {args.checkpoint!r}; pass "
                               "--calibration FILE")
    if args.clearance and args.leave_one_clip_out:
        raise CalibrationError("--clearance measures the file's own clearance radii; it does not "
                               "combine with --leave-one-clip-out (which recalibrates)")
    _sensor(args)  # a bad --sensor fails before the long part
    cal = load(cal_path, horizon=25)
    if args.fixed and cal.scale is not None:  # the same file's unconditional radii
        import dataclasses

        cal = dataclasses.replace(cal, scale=None, scale_quantiles=None)
    specs = expand_data(args.data)
    if args.split != "all":
        specs = _select(specs, (args.split,), _log)
    if not specs:
        raise CalibrationError(f"no {args.split}-split clips among {args.data}")
    used = _normalised(cal.sources)
    in_sample = [s for s in specs if _normalise(s) in used]
    if in_sample and not args.leave_one_clip_out:
        _log(f"note: {len(in_sample)} of the {len(specs)} clips were used for this calibration "
             "(in-sample coverage)")
    model, label = resolve_forecaster(args.checkpoint)
    windows = load_windows(specs, _strides(args), progress=not args.no_progress)
    if args.leave_one_clip_out:
        report = leave_one_clip_out(model, windows, cal.alphas, cal.groups,
                                    progress=not args.no_progress, forecaster_name=label,
                                    dt=cal.dt, scale=cal.scale)
    else:
        report = coverage(cal, model, windows, progress=not args.no_progress)
    if args.clearance:
        report["clearance"] = _clearance_coverage(cal, model, specs, args)
    report.update(calibration=str(cal_path), checkpoint=label, data=list(args.data),
                  split=args.split, in_sample_clips=len(in_sample), clips=len(specs))
    print(format_coverage(report, args.alpha))
    if args.clearance:
        print(_format_clearance(report["clearance"], args.alpha or cal.alphas, cal.dt))
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(report, indent=1) + "\n")
        print(f"wrote {path}")
    return 0


def _clearance_coverage(cal, model, specs: list[str], args) -> dict:
    """Coverage of the file's clearance radii on full-speed rollouts of ``specs``."""
    from forecaster import clearance

    if cal.clearance_m is None:
        raise CalibrationError("--clearance: the calibration has no clearance radii (field "
                               "'clearance_m'); recalibrate with `forecaster calibrate "
                               "--clearance`")
    scores = clearance.rollout_scores(model, specs, args.clearance_stride,
                                      progress=not args.no_progress, sensor=_sensor(args),
                                      lost_frames=args.lost_frames)
    return clearance.clearance_coverage(scores, cal.clearance_m, cal.alphas,
                                        cal.clearance_near_m)


def _format_clearance(report: dict, alphas, dt: float) -> str:
    cols = [int(round(s / dt)) - 1 for s in (0.4, 1.0)]
    lines = [f"clearance coverage (true clearance >= forecast - radius, windows forecast within "
             f"{report['near_m']} m of the full-speed robot)",
             f"{'source':<14}{'alpha':>7}{'target':>8}{'400 ms':>9}{'1000 ms':>9}{'min':>9}"
             f"{'r 400ms':>10}{'r 1000ms':>10}"]
    for source, row in report["sources"].items():
        for alpha in alphas:
            cell = row["per_alpha"].get(f"{alpha:g}")
            if cell is None:
                continue
            cov = [float("nan") if c is None else c for c in cell["covered"]]
            lines.append(f"{source:<14}{alpha:>7g}{cell['target']:>8.3f}"
                         + "".join(f"{cov[k]:>9.3f}" for k in cols)
                         + f"{np.nanmin(cov) if np.isfinite(cov).any() else np.nan:>9.3f}"
                         + "".join(f"{cell['radius_m'][k]:>10.3f}" for k in cols))
    return "\n".join(lines)


def _clearance_args(p: argparse.ArgumentParser, near: bool) -> None:
    from forecaster.clearance import DEFAULT_NEAR_M, DEFAULT_STRIDE

    p.add_argument("--clearance-stride", type=int, default=DEFAULT_STRIDE, metavar="N",
                   help=f"rollout steps between clearance windows (default {DEFAULT_STRIDE})")
    if near:
        p.add_argument("--clearance-near", type=float, default=DEFAULT_NEAR_M, metavar="M",
                       help="only frames forecast within M metres of the robot score (default "
                            f"{DEFAULT_NEAR_M})")
    p.add_argument("--sensor", nargs="+", metavar="FIELD=VALUE",
                   help="forecast from the history as this sensor delivers it in the clearance "
                        "rollouts (hrc_env.sensor.SensorConfig: noise_m, dropout, offset_m, "
                        "occlusion, occlusion_s; "
                        "latency is the shield's ShieldConfig.latency_s), scored against the "
                        "true future; default: an exact sensor")
    p.add_argument("--lost-frames", default="restore", choices=["restore", "hold"],
                   help="with --sensor dropout: put lost frames back as the shield does "
                        "(restore, the default; ShieldConfig.lost_frames) or forecast from the "
                        "repeated frames (hold, as before 2026-12-25's tenth session)")


def _normalise(spec: str) -> str:
    """A clip spec with its file path made absolute (so relative and absolute specs match)."""
    import os

    source, sep, arg = spec.partition(":")
    if sep and os.path.exists(arg):
        return f"{source}:{os.path.realpath(arg)}"
    return spec


def _normalised(specs) -> set[str]:
    return {_normalise(s) for s in specs}


def _data_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", nargs="+", required=True, metavar="SPEC",
                   help="motion specs or folders (hrc_env.motion), and operators:SPLIT:N[:START] "
                        "for the first N procedural operators of a seed split (the ones `eval "
                        "curves --split SPLIT` plays), e.g. DIR_OF_RECORDINGS "
                        "operators:validation:40")
    p.add_argument("--stride", type=int, default=None,
                   help=f"frames between window starts (default {DEFAULT_STRIDE['default']}; "
                        f"procedural {DEFAULT_STRIDE['procedural']})")
    p.add_argument("--source-stride", nargs="+", metavar="SOURCE=N",
                   help="per-source stride, e.g. procedural=10")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def register(groups) -> None:
    """Add the calibration commands to the ``chico-hrc`` parser groups."""
    p = groups["forecaster"].add_parser(
        "calibrate",
        help="split-conformal forecast margins (per look-ahead frame) on validation data",
        description="Forecast every validation window, score each by the largest joint error "
                    "of each joint group, and write the conformal radius per alpha, group and "
                    "frame as JSON: the margin the forecast shield adds to the operator's "
                    "capsules. Only validation-split clips are used (test never; training "
                    "clips with --allow-train).")
    p.add_argument("--checkpoint", default="sesgcn",
                   help="forecaster: a checkpoint .pt, or sesgcn (shipped student, the "
                        "default), sts, zero_velocity, const_velocity")
    _data_args(p)
    p.add_argument("--alpha", nargs="+", type=_alpha, default=list(DEFAULT_ALPHAS),
                   metavar="A", help="miscoverage levels in (0, 1) (default: "
                                     f"{' '.join(map(str, DEFAULT_ALPHAS))})")
    p.add_argument("--groups", default=DEFAULT_GROUPING, choices=sorted(GROUPINGS),
                   help=f"joint grouping: one radius per group and frame (default: "
                        f"{DEFAULT_GROUPING})")
    p.add_argument("--per-group", action="store_true",
                   help="each group's own quantile (covers each group alone) instead of radii "
                        "that cover all groups of a window at once")
    p.add_argument("--scale", default="none", choices=["none", *SCALE_KINDS],
                   help="locally weighted margins: divide each error by an observed scale "
                        "(speed: the operator's recent joint speeds; displacement: the "
                        "forecast's own displacement), so the radius grows with motion "
                        "(default none: unconditional radii only; the file keeps both)")
    p.add_argument("--scale-reduce", default=Scale.reduce, choices=SCALE_REDUCE,
                   help=f"pool the scale over joints (default {Scale.reduce})")
    p.add_argument("--scale-floor", type=float, default=Scale.floor_mps, metavar="M_PER_S",
                   help=f"floor speed added to the scale, m/s (default {Scale.floor_mps})")
    p.add_argument("--scale-frames", type=int, default=Scale.frames, metavar="N",
                   help=f"observed frames the speed is measured over (default {Scale.frames})")
    p.add_argument("--out", default=None, metavar="FILE.json",
                   help="output (default for a checkpoint X.pt: X.calibration.json beside it)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--allow-train", action="store_true",
                   help="also use training-split clips (their errors understate the forecaster's)")
    p.add_argument("--clearance", action="store_true",
                   help="also store clearance radii (ShieldConfig(margins='clearance')): roll the "
                        "cell out at full speed on every clip and take the quantiles of how much "
                        "closer than forecast the operator truly came to the robot")
    _clearance_args(p, near=True)
    p.set_defaults(func=calibrate_command)

    p = groups["eval"].add_parser(
        "coverage",
        help="empirical coverage of a forecast calibration per source and horizon",
        description="Fraction of windows whose whole true pose lies within the calibrated "
                    "radii of the forecast, per source, alpha and look-ahead frame, next to the "
                    "target 1 - alpha. Prints 400 ms and 1000 ms; the JSON has every frame and "
                    "each group.")
    p.add_argument("--calibration", default=None, metavar="FILE",
                   help="calibration JSON (default: the forecaster's shipped file, or "
                        "X.calibration.json beside a checkpoint X.pt)")
    p.add_argument("--checkpoint", default="sesgcn",
                   help="forecaster: a checkpoint .pt, or sesgcn (the default), sts, "
                        "zero_velocity, const_velocity")
    _data_args(p)
    p.add_argument("--split", default="all", choices=["all", "train", "val", "test"],
                   help="keep only clips of this role (recorded: forecaster.data.split_role; "
                        "procedural: the seed split; default: all)")
    p.add_argument("--alpha", nargs="+", type=_alpha, default=None, metavar="A",
                   help="alphas to print (default: all calibrated; the JSON has all)")
    p.add_argument("--leave-one-clip-out", action="store_true",
                   help="honest coverage of recorded clips (no test split exists for them): "
                        "recalibrate on --data without each vicon/bvh clip in turn (groups and "
                        "alphas of --calibration) and measure it on that clip")
    p.add_argument("--fixed", action="store_true",
                   help="report the file's unconditional radii even when it has an observed "
                        "scale (default: the adaptive radii of a scaled file)")
    p.add_argument("--clearance", action="store_true",
                   help="also report the coverage of the file's clearance radii on full-speed "
                        "rollouts of the clips")
    _clearance_args(p, near=False)
    p.add_argument("--json", default=None, metavar="OUT", help="write the report here")
    p.set_defaults(func=coverage_command)
