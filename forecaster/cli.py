"""Commands this package adds to ``chico-hrc`` (see ``hrc_env/cli.py``).

``forecaster train``, ``forecaster eval`` and ``bench forecaster``: thin wrappers over
:func:`forecaster.train.train_from_specs`, :func:`forecaster.evaluate.evaluate` and
:func:`forecaster.bench.benchmark`.
"""

from __future__ import annotations

import argparse
import json
import sys

from forecaster import registry
from forecaster.errors import ForecasterError


def _guard(func):
    """Report a ForecasterError as one line (exit 2), like the package's other errors."""

    def run(args):
        try:
            return func(args)
        except ForecasterError as exc:
            print(f"chico-hrc: error: {exc}", file=sys.stderr)
            return 2

    return run


def _unit_interval(zero_allowed: bool):
    """argparse type: a float in (0, 1), or in [0, 1) with ``zero_allowed``."""
    interval = "[0, 1)" if zero_allowed else "(0, 1)"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected a number in {interval}, got {text!r}") from None
        if not (0.0 < value < 1.0 or (zero_allowed and value == 0.0)):
            raise argparse.ArgumentTypeError(f"expected a number in {interval}, got {value}")
        return value

    return parse


def _train(args) -> int:
    from forecaster.train import TrainConfig, phase_config, train_from_specs
    from hrc_env.cli import output_dir

    output_dir(args.out)  # before minutes of clip loading and training
    base = TrainConfig.for_arch(args.arch)
    milestones = None if args.milestones is None else tuple(sorted(args.milestones))
    mlp = {k: v for k, v in (("mlp_hidden", args.hidden), ("mlp_blocks", args.blocks),
                             ("dct_coefficients", args.dct_coefficients),
                             ("mlp_pose_weight", args.pose_weight)) if v is not None}
    if mlp and not base.is_mlp:
        raise ForecasterError(f"--hidden, --blocks, --dct-coefficients and --pose-weight are "
                              f"options of --arch dctmlp, not {args.arch}")
    config = TrainConfig(
        **mlp, arch=args.arch, predict_offsets=not args.absolute,
        displacement_input=not args.pose_input, mirror=not args.no_mirror,
        teacher=phase_config(base.teacher, epochs=args.teacher_epochs, batch_size=args.batch,
                             lr=args.teacher_lr if args.teacher_lr is not None else args.lr,
                             milestones=milestones,
                             decay_adjacency=args.no_adjacency_decay not in ("teacher", "both")),
        student=phase_config(base.student, epochs=args.student_epochs, batch_size=args.batch,
                             lr=args.student_lr if args.student_lr is not None else args.lr,
                             milestones=milestones,
                             decay_adjacency=args.no_adjacency_decay not in ("student", "both")),
        seed=args.seed, device=args.device, threads=args.threads,
        time_budget_s=args.time_budget, teacher_share=args.teacher_share, distill=args.distill,
        progress=not args.no_progress, rotate_deg=args.rotate,
        time_scale=tuple(sorted(args.time_scale)), bone_scale=args.bone_scale,
        joint_offset=args.joint_offset, input_noise=args.input_noise,
        input_dropout=args.input_dropout, sensor_spread=args.sensor_spread,
        sensor_clean=args.sensor_clean,
        init_student=args.init_student, distill_from=args.distill_from,
    )
    config.model_config()  # a bad --hidden / --dct-coefficients fails before the clips load
    stride = {"default": args.stride}
    for item in args.source_stride or []:
        source, sep, value = item.partition("=")
        if not sep or not value.isdigit() or int(value) < 1:
            raise ForecasterError(f"--source-stride wants SOURCE=N with N >= 1, got {item!r}")
        stride[source] = int(value)
    result = train_from_specs(args.data, args.out, val=args.val, config=config,
                              stride=stride, resume=not args.no_resume)
    print(json.dumps({"teacher": str(result.teacher_path), "student": str(result.student_path),
                      "log": str(result.log_path), "teacher_val_mm": result.teacher_val,
                      "student_val_mm": result.student_val,
                      "teacher_epochs": result.teacher_epochs,
                      "student_epochs": result.student_epochs, "wall_s": round(result.wall_s, 1),
                      "parameters": result.parameters, "nonzero": result.nonzero}, indent=2))
    return 0


def _anchor(args) -> int:
    from forecaster.checkpoint import anchor

    path = anchor(args.checkpoint, args.seconds, args.out, overwrite=args.overwrite)
    print(json.dumps({"checkpoint": str(path), "velocity_anchor_s": args.seconds}))
    return 0


def _eval(args) -> int:
    from pathlib import Path

    import forecaster
    from forecaster.data import expand_specs, load_motions, make_windows, split_role
    from forecaster.evaluate import evaluate, format_table, plot_per_joint, write_json

    specs = expand_specs(args.data)
    if args.split != "all":
        specs = [s for s in specs if split_role(s) == args.split]
    if not specs:
        raise ForecasterError(f"no clips in split {args.split!r} among {args.data}")
    linear = None
    if args.fit_linear is not None:  # fit before the long evaluation, so bad specs fail fast
        from forecaster.baselines import LinearRegression

        fit_specs = [s for s in expand_specs(args.fit_linear or args.data)
                     if split_role(s) == "train"]
        if not fit_specs:
            raise ForecasterError(f"--fit-linear: no training-split clips among "
                                  f"{args.fit_linear or args.data}")
        linear = LinearRegression(ridge=args.ridge).fit(
            make_windows(load_motions(fit_specs), stride=2))
    sensor = None
    if args.sensor:  # a bad --sensor fails before the clips load
        from forecaster.calibration_cli import sensor_fields

        sensor = {k: v for k, v in sensor_fields(args.sensor).items() if k != "latency_s"}
    learnt = _learnt_models(args.checkpoint, fast=not args.eager)  # bad files fail before loading
    windows, stale = _through_sensor(make_windows(load_motions(specs), stride=args.stride),
                                     sensor, args.seed, restore=args.lost_frames == "restore")
    models = {**learnt, **{name: forecaster.make(name) for name in registry.BASELINES}}
    if linear is not None:
        models["linear"] = linear
    report = evaluate(models, windows, group=args.group, stale=stale)
    print(format_table(report))
    if args.json:
        write_json(report, args.json)
        print(f"wrote {args.json}")
    plot = args.plot or (str(Path(args.json).with_suffix(".png")) if args.json else None)
    if plot:
        from hrc_env.skeleton import JOINT_NAMES

        plot_per_joint(report, plot, JOINT_NAMES)
        print(f"wrote {plot}")
    return 0


def _through_sensor(windows, sensor: dict[str, float] | None, seed: int, restore: bool = True):
    """``(windows, stale)``: ``windows`` with their observed frames as ``sensor`` (noise_m,
    dropout, offset_m) delivers them, drawn with ``seed``; the future stays true. With
    ``restore`` the lost frames are put back as the shield does (``ShieldConfig.lost_frames``)
    and ``stale`` ``(N,)`` says how far to read each forecast ahead; else None. Unchanged for
    no sensor or an all-zero one."""
    if not sensor or not any(sensor.values()):
        return windows, None
    import dataclasses

    import numpy as np

    from forecaster.augment import corrupt_windows

    seen, delivered = corrupt_windows(windows.past, np.random.default_rng(seed), **sensor,
                                      return_delivered=True)
    stale = None
    if restore and not delivered.all():
        from hrc_env.sensor import restore_lost

        seen, stale = restore_lost(seen, delivered)
    return dataclasses.replace(windows, past=seen.astype(np.float64)), stale


def _learnt_models(checkpoints: list[str] | None, fast: bool) -> dict:
    """Model label -> forecaster for ``forecaster eval``: the shipped student without
    checkpoints, else each checkpoint labelled by its architecture (``sesgcn``, ``dctmlp``),
    with its folder name (``shipped`` for a name) added where two share one. A learnt registered
    name (``sesgcn``, ``dctmlp``, ``sts``) stands for its shipped weights, as in the env's
    ``forecaster=``; a gated name (``dctmlp_gated``) for its two shipped nets, on their fast
    paths whatever ``fast`` says."""
    import forecaster
    from pathlib import Path

    if not checkpoints:
        return {"sesgcn": forecaster.load_pretrained(fast=fast)}
    gated = {c: registry.resolve(c) for c in checkpoints if c in registry.GATED}
    checkpoints = [c for c in checkpoints if c not in gated]
    paths = [registry.weights_path(c) or c for c in checkpoints]
    for name, path in zip(checkpoints, paths):
        if path != name and not Path(path).is_file():
            raise ForecasterError(f"--checkpoint {name}: no shipped weights at {str(path)!r}")
    loaded = [(str(c), forecaster.load(c, fast=fast)) for c in paths]
    archs = [m.name.rsplit("_", 1)[0] for _, m in loaded]
    tags = ["shipped" if p != n else Path(p).parent.name for n, p in zip(checkpoints, paths)]
    out = {}
    for (path, model), arch, tag in zip(loaded, archs, tags):
        label = arch if archs.count(arch) == 1 else f"{arch}:{tag}"
        if label in out:
            label = f"{arch}:{path}"
        out[label] = model
    return {**out, **gated}


def _bench(args) -> int:
    from forecaster.bench import benchmark

    print(json.dumps(benchmark(args.checkpoint, repeats=args.repeats), indent=2))
    return 0


def register(groups) -> None:
    """Add this package's commands to the ``chico-hrc`` parser groups."""
    from forecaster.augment import AugmentConfig  # numpy only: keeps the CLI quick to start

    p = groups["forecaster"].add_parser(
        "train",
        help="teacher-student training of SeS-GCN (or training of the DCT-MLP) on motion specs",
        description="Train the dense teacher, derive masks |tanh(W)| > 0.03, train the sparse "
                    "student; writes teacher.pt, student.pt, log.csv, last.pt (resume) to --out. "
                    "--arch dctmlp trains the DCT-MLP in one phase (student.pt, no teacher).")
    p.add_argument("--data", nargs="+", required=True, metavar="SPEC",
                   help="motion specs, files or folders (hrc_env.motion), e.g. "
                        "procedural:hammer:0 DATA/motion")
    p.add_argument("--val", nargs="+", default=None, metavar="SPEC",
                   help="validation clips (default: CHICO subjects S00/S04 and the recorded "
                        "validation clips of forecaster.data's split among --data)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--arch", default="sesgcn", choices=registry.LEARNT,
                   help="network: sesgcn (SeS-GCN), sts (STS-GCN ablation) or dctmlp (residual "
                        "MLP over DCT trajectory coefficients) (default sesgcn)")
    p.add_argument("--hidden", type=int, default=None,
                   help="dctmlp: width of the MLP (default 256)")
    p.add_argument("--blocks", type=int, default=None,
                   help="dctmlp: residual blocks (default 3)")
    p.add_argument("--dct-coefficients", type=int, default=None, metavar="K",
                   help="dctmlp: forecast DCT coefficients per coordinate, 1-25 (default 12)")
    p.add_argument("--pose-weight", type=float, default=None, metavar="W",
                   help="dctmlp: weight of the last observed pose among the inputs; 0 gives the "
                        "net only the motion, which no sensor's joint placement changes "
                        "(default 1)")
    p.add_argument("--teacher-epochs", type=int, default=None,
                   help="epochs of the dense teacher (default 25)")
    p.add_argument("--student-epochs", type=int, default=None,
                   help="epochs of the sparse student, or of the dctmlp's one phase (default "
                        "20; 60 for dctmlp)")
    p.add_argument("--batch", type=int, default=None, help="batch size (default 64)")
    p.add_argument("--lr", type=float, default=None,
                   help="learning rate of both phases (default 0.1; 1e-3 for dctmlp)")
    p.add_argument("--teacher-lr", type=float, default=None,
                   help="learning rate of the teacher (default: --lr)")
    p.add_argument("--student-lr", type=float, default=None,
                   help="learning rate of the student (default: --lr)")
    p.add_argument("--absolute", action="store_true",
                   help="forecast absolute body-frame poses (official) instead of displacements")
    p.add_argument("--pose-input", action="store_true",
                   help="feed plain body-frame poses (official) instead of displacements")
    p.add_argument("--no-mirror", action="store_true", help="no left-right mirroring")
    defaults = AugmentConfig()  # TrainConfig's defaults (forecaster.train imports torch)
    p.add_argument("--rotate", type=float, default=defaults.rotate_deg, metavar="DEG",
                   help="augmentation: turn each training window about z in its body frame by "
                        "up to DEG degrees (0: off)")
    p.add_argument("--time-scale", type=float, nargs=2, default=list(defaults.time_scale),
                   metavar=("LOW", "HIGH"),
                   help="augmentation: replay training windows at a speed factor drawn from "
                        "[LOW, HIGH] (1 1: off; e.g. 0.8 1.2)")
    p.add_argument("--bone-scale", type=float, default=defaults.bone_scale, metavar="FRACTION",
                   help="augmentation: scale each bone (left and right alike) by up to "
                        "+-FRACTION (0: off; e.g. 0.05)")
    p.add_argument("--joint-offset", type=float, default=defaults.joint_offset, metavar="M",
                   help="augmentation: offset every joint but the pelvis by a constant drawn "
                        "per window with this std, m (0: off; e.g. 0.1)")
    p.add_argument("--input-noise", type=float, default=defaults.input_noise, metavar="M",
                   help="augmentation: noise of this std (m) on every observed joint, the "
                        "target left clean: a noisy sensor (0: off; e.g. 0.02)")
    p.add_argument("--input-dropout", type=float, default=defaults.input_dropout, metavar="P",
                   help="augmentation: each observed frame lost (the previous one repeats) "
                        "with probability P (0: off; e.g. 0.05)")
    p.add_argument("--sensor-spread", action="store_true",
                   help="augmentation: each training window draws its own noise std and loss "
                        "probability, uniform up to --input-noise and --input-dropout: one "
                        "net for a range of sensors, exact ones included")
    p.add_argument("--sensor-clean", type=float, default=defaults.sensor_clean,
                   metavar="FRACTION",
                   help="augmentation: leave this fraction of training windows exact under "
                        "--input-noise / --input-dropout (0: corrupt every window; e.g. 0.5)")
    p.add_argument("--no-adjacency-decay", nargs="?", const="both", default=None,
                   choices=("teacher", "student", "both"), metavar="PHASE",
                   help="no weight decay on the graph matrices A and T in PHASE (teacher, "
                        "student or both, the default): an undecayed teacher keeps its deep "
                        "layers alive for the masks")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of initialisation and batch order (default 0)")
    p.add_argument("--device", default="cpu", help="torch device, e.g. cuda (default cpu)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--time-budget", type=float, default=None, metavar="SECONDS",
                   help="wall-clock budget of the whole run: loading the clips and both phases "
                        "(half each unless --teacher-share says otherwise; default: no budget, the "
                        "epochs decide)")
    p.add_argument("--teacher-share", type=_unit_interval(zero_allowed=False), default=0.5,
                   metavar="FRACTION",
                   help="fraction of --time-budget given to the teacher (the student gets the "
                        "rest, including any time the teacher leaves unused; default 0.5)")
    p.add_argument("--distill", type=_unit_interval(zero_allowed=True), default=0.0,
                   metavar="WEIGHT",
                   help="weight in [0, 1) of the teacher's forecast as a second target of the "
                        "student (default 0: the official recipe, the teacher only gives the "
                        "masks)")
    p.add_argument("--distill-from", default=None, metavar="CHECKPOINT",
                   help="distil this trained forecaster (any architecture of the same layout, "
                        "e.g. assets/dctmlp.pt) instead of the run's own teacher; needs "
                        "--distill, works with --init-student")
    p.add_argument("--init-student", default=None, metavar="CHECKPOINT",
                   help="fine-tune this student (weights and masks, e.g. "
                        "assets/sesgcn_student.pt): no teacher phase, the student phase gets "
                        "the whole budget and keeps the checkpoint's sparsity (default: train "
                        "a teacher and a fresh student)")
    p.add_argument("--stride", type=int, default=1,
                   help="frames between training window starts (validation uses 1; default 1)")
    p.add_argument("--source-stride", nargs="+", metavar="SOURCE=N",
                   help="per-source training stride, e.g. procedural=6 (default: --stride for "
                        "every source)")
    p.add_argument("--milestones", type=float, nargs="+", default=None, metavar="FRACTION",
                   help="progress fractions of each phase where lr is multiplied by 0.1 "
                        "(default: the official 10/60 25/60 30/60 40/60)")
    p.add_argument("--no-resume", action="store_true", help="ignore an existing last.pt")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_guard(_train))

    p = groups["forecaster"].add_parser(
        "anchor",
        help="copy a graph checkpoint with its first forecast frames anchored to constant "
             "velocity",
        description="Write a copy of a SeS-GCN / STS-GCN checkpoint whose forecast blends "
                    "towards constant-velocity extrapolation with weight exp(-t / SECONDS) at "
                    "look-ahead t (weights unchanged; 0 removes the anchor). Choose SECONDS on "
                    "validation clips with `forecaster eval`.")
    p.add_argument("--checkpoint", required=True, help="graph-network checkpoint to copy")
    p.add_argument("--seconds", type=float, required=True,
                   help="time constant of the anchor, s (the shipped student: 0.1)")
    p.add_argument("--out", required=True, help="new checkpoint file")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.set_defaults(func=_guard(_anchor))

    p = groups["forecaster"].add_parser(
        "eval",
        help="MPJPE at 400 ms / 1000 ms of a checkpoint and the baselines",
        description="MPJPE per clip (or action) and per source for the model, zero velocity and "
                    "constant velocity; prints a table, writes JSON and a per-joint plot.")
    p.add_argument("--checkpoint", nargs="+", default=None, metavar="CHECKPOINT",
                   help="checkpoints (or learnt names: sesgcn, dctmlp, sts, for their shipped "
                        "weights) to evaluate side by side, labelled by architecture (default: "
                        "the shipped student)")
    p.add_argument("--data", nargs="+", required=True, metavar="SPEC",
                   help="motion specs, files or folders to evaluate on")
    p.add_argument("--split", default="all", choices=["all", "train", "val", "test"],
                   help="keep only clips of this role in forecaster.data's split (default all)")
    p.add_argument("--group", default="clip", choices=["clip", "action"],
                   help="rows of the table: one per clip or per action (default clip)")
    p.add_argument("--stride", type=int, default=1,
                   help="frames between evaluation windows (default 1)")
    p.add_argument("--json", default=None, help="write results JSON here (default: none)")
    p.add_argument("--plot", default=None, help="per-joint PNG (default: next to --json)")
    p.add_argument("--eager", action="store_true", help="evaluate the eager torch model")
    p.add_argument("--sensor", nargs="+", metavar="FIELD=VALUE",
                   help="forecast from the observed frames as this sensor delivers them "
                        "(hrc_env.sensor.SensorConfig: noise_m, dropout, offset_m, occlusion, "
                        "occlusion_s; the offset "
                        "drawn per window), scored against the true future; default: exact")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the --sensor draws (default 0)")
    p.add_argument("--lost-frames", default="restore", choices=["restore", "hold"],
                   help="with --sensor dropout: put lost frames back and read a stale "
                        "window's forecast ahead, as the shield does (restore, the default), "
                        "or forecast from the repeated frames (hold)")
    p.add_argument("--fit-linear", nargs="*", default=None, metavar="SPEC",
                   help="also report a ridge-regression baseline fitted on the training-split "
                        "clips of these specs (none given: of --data), windows every 2 frames")
    p.add_argument("--ridge", type=float, default=1.0,
                   help="ridge penalty of --fit-linear (inputs in metres; default 1.0)")
    p.set_defaults(func=_guard(_eval))

    p = groups["bench"].add_parser(
        "forecaster",
        help="forecaster latency: eager torch vs the exported path, batch 1 and 64",
        description="Median latency on one CPU thread; prints JSON.")
    p.add_argument("--checkpoint", default=None, help="checkpoint (default: the shipped student)")
    p.add_argument("--repeats", type=int, default=200,
                   help="timed calls per configuration (default 200)")
    p.set_defaults(func=_guard(_bench))
