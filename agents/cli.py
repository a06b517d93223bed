"""Commands this package adds to ``chico-hrc`` (see ``hrc_env/cli.py``).

``train ppo``, ``eval curves`` and the top-level ``demo``: thin wrappers over
:func:`agents.ppo.train`, :func:`agents.curves.run_curves` and :func:`agents.demo.run_demo`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys


def _csv_list(text: str) -> tuple[str, ...]:
    return tuple(s.strip() for s in text.split(",") if s.strip())


def _controller_list(text: str) -> tuple[str, ...]:
    """Comma-separated controller specs, where a spec's own parameters may hold commas too:
    ``"full_speed,forecast_yield:threshold=0.13,margin_rate=0.05"`` is two specs (after a spec
    with parameters, a piece that does not start with a controller name continues it)."""
    from agents.controllers import CONTROLLERS

    specs: list[str] = []
    for piece in _csv_list(text):
        if specs and ":" in specs[-1] and piece.partition(":")[0] not in CONTROLLERS:
            specs[-1] += "," + piece
        else:
            specs.append(piece)
    return tuple(specs)


def _shield_fields(items, option: str = "--shield-config") -> dict | None:
    """``FIELD=VALUE`` words -> a dict (:func:`hrc_env.config.field_words`)."""
    from hrc_env.config import field_words

    return field_words(items, option)


def _train_ppo(args: argparse.Namespace) -> int:
    from agents.lagrange import LagrangeConfig
    from agents.ppo import TrainConfig, train
    from hrc_env.cli import output_dir

    output_dir(args.out)  # an unwritable folder fails now, not after training
    cfg = TrainConfig(
        out=args.out, timesteps=args.timesteps, n_envs=args.n_envs, cost_weight=args.cost_weight,
        seed=args.seed, config=args.config, resume=args.resume, lagrangian=args.lagrangian,
        lagrange=LagrangeConfig(cost_limit=args.cost_limit, init=args.lagrange_init,
                                lr=args.lambda_lr),
        checkpoint_freq=args.checkpoint_freq, eval_freq=args.eval_freq,
        eval_episodes=args.eval_episodes, episode_steps=args.episode_steps,
        motion=tuple(args.motion) if args.motion else None, forecaster=args.forecaster,
        shield=not args.no_shield, cost_moving_only=args.cost_moving_only,
        shield_config=_shield_fields(args.shield_config),
        vec_env=args.vec_env, progress_bar=not args.no_progress, verbose=args.verbose,
        initial_action=args.initial_action, update_threads=args.update_threads,
    )
    if args.seeds is not None or args.ray is not None:
        return _train_seeds(cfg, args)
    try:
        result = train(cfg)
    except KeyboardInterrupt:
        print(f"interrupted: checkpoint saved in {args.out}/checkpoints; continue with --resume")
        return 130
    print(json.dumps({"out": str(result.out), "timesteps": result.timesteps,
                      "resumed_from": result.resumed_from, "wall_s": round(result.wall_s, 1),
                      "env_steps_per_s": round(result.steps_per_s, 1),
                      "collect_steps_per_s": round(result.collect_steps_per_s, 1),
                      "cost_weight": result.cost_weight}))
    return 0


def _train_plot(args: argparse.Namespace) -> int:
    from agents.training_curves import plot_training

    print(json.dumps({"plot": str(plot_training(args.runs, args.out))}))
    return 0


def _train_seeds(cfg, args: argparse.Namespace) -> int:
    """``train ppo --seeds``: one run per seed (locally or on Ray), one JSON line per run."""
    from tqdm import tqdm

    from agents.seeds import parse_seeds, train_seeds

    seeds = parse_seeds(args.seeds) if args.seeds is not None else (cfg.seed,)
    bar = tqdm(total=len(seeds), desc="runs", unit="run",
               disable=args.no_progress or args.ray is None)  # locally: SB3's bar per run

    def report(run) -> None:
        bar.update()
        line = {"seed": run.seed, "out": str(run.out)}
        if run.error is not None:
            line["error"] = run.error
        else:
            line.update(timesteps=run.result.timesteps, skipped=run.skipped,
                        wall_s=round(run.result.wall_s, 1),
                        env_steps_per_s=round(run.result.steps_per_s, 1))
        bar.write(json.dumps(line))

    try:
        runs = train_seeds(cfg, seeds, ray=args.ray, retries=args.retries, on_done=report)
    except KeyboardInterrupt:
        print(f"interrupted: finished runs and checkpoints are in {args.out}/seed_*; continue "
              f"with the same command and --resume", file=sys.stderr)
        return 130
    finally:
        bar.close()
    failed = [r for r in runs if r.error is not None]
    if failed:
        print(f"chico-hrc: error: {len(failed)} of {len(runs)} runs failed (seeds "
              f"{', '.join(str(r.seed) for r in failed)}); the others are kept; re-run with "
              f"--resume to retry only the failed ones", file=sys.stderr)
        return 1
    return 0


def _eval_curves(args: argparse.Namespace) -> int:
    from agents.curves import Y_METRICS, CurveConfig, plot_curves, run_curves, summarise
    from agents.distributed import JobsFailed
    from hrc_env.cli import output_dir

    output_dir(args.out)
    if args.replot:
        summary = summarise(args.out)
        for y in (y for y in Y_METRICS if y in summary[0]):
            print(plot_curves(args.out, y))
        return 0
    cfg = CurveConfig(
        out=args.out, episodes=args.episodes, motions=tuple(args.motion or ()),
        controllers=(_controller_list(args.controllers) if args.controllers
                     else CurveConfig.controllers),
        policies=tuple(args.policy or ()), seconds=args.seconds, workers=args.workers,
        seed=args.seed, forecaster=args.forecaster, progress=not args.no_progress,
        split=args.split, ray=args.ray, retries=args.retries, turn_taking=args.turn_taking,
        sensor=tuple((_shield_fields(args.sensor, "--sensor") or {}).items()),
    )
    try:
        out = run_curves(cfg)
    except JobsFailed as exc:
        print(f"chico-hrc: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"interrupted: the finished episodes are in {args.out}/episodes.csv; run the "
              f"same command again to resume", file=sys.stderr)
        return 130
    print(json.dumps({"episodes": str(out / "episodes.csv"), "curves": str(out / "curves.csv"),
                      "plot": str(out / "curves.png")}))
    return 0


def _demo(args: argparse.Namespace) -> int:
    if not os.environ.get("DISPLAY"):  # headless: MuJoCo's EGL backend (must precede its import)
        os.environ.setdefault("MUJOCO_GL", "egl")
    from agents.demo import DemoConfig, run_demo
    from hrc_env.cli import output_dir

    output_dir(args.out)  # before the episode is simulated
    controllers = (args.controller,) if args.controller else _controller_list(args.compare)
    result = run_demo(DemoConfig(
        out=args.out, controllers=controllers, motion=args.motion, operator=args.operator,
        search=args.search, min_cycles=args.min_cycles, seconds=args.seconds, seed=args.seed,
        width=args.width, height=args.height, progress=not args.no_progress))
    op = result["operator"]
    where = ("" if op["test_split_index"] is None
             else f"test-split operator {op['test_split_index']}, ")
    print(f"operator: {op['motion']} ({where}chosen by {op['chosen_by']})")
    for run in result["runs"]:
        print(json.dumps(run))
    print(result["video"])
    print(result["frame"]["file"])
    return 0


def _ray_arguments(p: argparse.ArgumentParser, job: str, retries: int = 2) -> None:
    p.add_argument("--ray", metavar="ADDRESS",
                   help=f"run each {job} as a Ray task: 'auto' (the running cluster), 'local' "
                        "(a fresh instance on this machine) or the head's HOST:PORT; needs "
                        "pip install 'chico-hrc[ray]' (default: local processes)")
    p.add_argument("--retries", type=int, default=retries,
                   help=f"Ray retries of a failed {job} before it is reported "
                        "(default %(default)s)")


def register(groups) -> None:
    """Add ``train ppo``, ``eval curves`` and ``demo``."""
    from agents.lagrange import LagrangeConfig
    from agents.ppo import VEC_ENVS, TrainConfig

    p = groups["train"].add_parser(
        "ppo", help="train a PPO speed policy with Stable-Baselines3",
        description="PPO on CHICO-HRC-v0 (forecast observations) with VecNormalize, checkpoints, "
                    "validation and episode safety metrics. Hyperparameters: "
                    "agents/hyperparams/ppo.yml (rl-baselines3-zoo format).")
    p.add_argument("--out", required=True, help="run folder (the final policy is written here)")
    p.add_argument("--timesteps", type=int, help="total env steps (default: YAML n_timesteps)")
    p.add_argument("--n-envs", "--num-envs", dest="n_envs", type=int,
                   help="parallel envs (default: YAML n_envs)")
    p.add_argument("--cost-weight", type=float,
                   help="reward weight of info['cost'] (default: YAML CostPenalty weight)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the policy, the envs and their operators (default 0)")
    p.add_argument("--seeds", metavar="LIST",
                   help="train one run per seed (e.g. 0,1,2) into OUT/seed_<seed>, one after "
                        "another or, with --ray, as parallel Ray tasks")
    _ray_arguments(p, "training run", retries=1)
    p.add_argument("--config", help="zoo-format hyperparameter YAML (default: the shipped one)")
    p.add_argument("--resume", action="store_true", help="continue from the newest checkpoint")
    p.add_argument("--lagrangian", action="store_true",
                   help="learn the cost weight (PPO-Lagrangian) instead of fixing it")
    p.add_argument("--cost-limit", type=float, default=LagrangeConfig.cost_limit,
                   help="Lagrangian target episode cost (default %(default)s)")
    p.add_argument("--lagrange-init", type=float, default=LagrangeConfig.init,
                   help="initial multiplier (default %(default)s)")
    p.add_argument("--lambda-lr", type=float, default=LagrangeConfig.lr,
                   help="multiplier learning rate (default %(default)s)")
    p.add_argument("--checkpoint-freq", type=int, default=TrainConfig.checkpoint_freq,
                   help="env steps between checkpoints (default %(default)s)")
    p.add_argument("--eval-freq", type=int, default=TrainConfig.eval_freq,
                   help="env steps between validation runs, 0 = none (default %(default)s)")
    p.add_argument("--eval-episodes", type=int, default=TrainConfig.eval_episodes,
                   help="validation episodes per run (default %(default)s)")
    p.add_argument("--episode-steps", type=int, help="episode length in steps (default 1500)")
    p.add_argument("--motion", nargs="+", help="train on these motion specs instead of "
                   "procedural train-split operators")
    p.add_argument("--forecaster", help="env forecaster (default: YAML, sesgcn)")
    p.add_argument("--cost-moving-only", action="store_true",
                   help="charge contacts only while the robot moves (contact with a stopped "
                        "robot is what ISO/TS 15066 permits)")
    p.add_argument("--shield-config", nargs="+", metavar="FIELD=VALUE", default=None,
                   help="ShieldConfig fields of the shield while training, e.g. "
                        "forecaster=const_velocity margins=clearance alpha=0.05 (numbers are "
                        "read as numbers; set on top of the config file's shield, else the "
                        "env's default shield)")
    p.add_argument("--no-shield", action="store_true",
                   help="observe the forecast but let the policy alone set the speed "
                        "(default: the forecast shield stays on, shielded RL)")
    p.add_argument("--initial-action", type=float, metavar="A",
                   help="start the policy's mean action at A in [-1, 1] (1: full speed; "
                        "default: SB3's 0, a stop)")
    p.add_argument("--vec-env", default="auto", choices=list(VEC_ENVS),
                   help="vectorised env: batched (all envs in one process, stepped as one "
                        "batch: agents.vec_env), sharded (one batched shard per CPU core, in "
                        "worker processes), subproc (one process per env), dummy (in process, "
                        "one after another) or auto (batched with more than one env; default "
                        "auto)")
    p.add_argument("--update-threads", type=int, metavar="N",
                   help="torch threads during each PPO update (the envs wait then; one "
                        "thread while collecting). A run alone on a machine: its core count, "
                        "e.g. 2; runs side by side: leave it (default: 1, as collection)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--verbose", type=int, default=0,
                   help="SB3 verbosity: 0 quiet, 1 training logs, 2 debug (default 0)")
    p.set_defaults(func=_train_ppo)

    p = groups["train"].add_parser(
        "plot", help="training curves of PPO runs (return, cost, cycles/min, moving collisions)",
        description="Draw return, episode cost, cycles/min and moving collisions/h against env "
                    "steps from each run's logs/progress.csv, one line per run, into a PNG.")
    p.add_argument("runs", nargs="+", metavar="RUN", help="`train ppo` run folders")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.set_defaults(func=_train_plot)

    p = groups["eval"].add_parser(
        "curves", help="safety-vs-throughput curves of the controllers",
        description="Sweep each controller's safety knob over seeded held-out episodes; write "
                    "DIR/episodes.csv, DIR/curves.csv (mean, bootstrap 95% CI, Pareto front) "
                    "and DIR/curves.png. Episodes are appended to episodes.csv as they finish; "
                    "the same command run again into the same DIR plays only the missing "
                    "ones.")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output folder for episodes.csv, curves.csv and the plots")
    p.add_argument("--episodes", type=int, default=5,
                   help="procedural operators per point (default %(default)s)")
    p.add_argument("--split", default="test", choices=("validation", "test"),
                   help="seed split of the procedural operators: test for results, validation "
                        "for choosing a controller or forecaster (default %(default)s)")
    p.add_argument("--motion", nargs="+", help="recorded clips (specs, files, folders, globs), "
                   "one episode each per point")
    p.add_argument("--policy", nargs="+", help="PPO policy folders (one point each)")
    p.add_argument("--controllers",
                   help="comma-separated controller names (each sweeps its knob) or specs such "
                        "as fixed_speed:0.5 (default: full_speed,fixed_speed,ssm,pfl,"
                        "forecast_yield)")
    p.add_argument("--seconds", type=float, default=60.0, help="episode length (default 60 s)")
    p.add_argument("--workers", type=int, default=1,
                   help="episode processes (default 1); with --ray local: the instance's CPUs")
    _ray_arguments(p, "episode")
    p.add_argument("--seed", type=int, default=0,
                   help="index of the first operator of the split and first reset seed "
                        "(default 0)")
    p.add_argument("--forecaster", help="forecaster of the forecast_yield sweep: a name "
                   "or a checkpoint path (default sesgcn)")
    from hrc_env.operator import TURN_TAKING

    p.add_argument("--turn-taking", choices=TURN_TAKING, default="reactive",
                   help="operators wait for the robot they see (reactive, the default) or "
                        "pace their bay picks to its nominal cycle (scripted: the benchmark "
                        "before reactive operators)")
    p.add_argument("--sensor", nargs="+", metavar="FIELD=VALUE",
                   help="what the robot sees of the operator, fields of hrc_env.sensor."
                        "SensorConfig: latency_s, noise_m, dropout, offset_m, occlusion, "
                        "occlusion_s (e.g. --sensor "
                        "latency_s=0.08 noise_m=0.01; default: an exact sensor)")
    p.add_argument("--replot", action="store_true",
                   help="only redo curves.csv and curves.png from DIR/episodes.csv")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_eval_curves)

    from agents.demo import DEFAULT_CONTROLLERS, DemoConfig

    p = groups[""].add_parser(
        "demo", help="the same operator with and without the forecast shield, side by side",
        description="Run the controllers (default: full speed with no safety layer, and the "
                    "forecast shield) on the same operator and reset seed, stepped in lockstep; "
                    "write DIR/episode.mp4 (tiled left to right; red banner: collision with the "
                    "robot moving, amber: the operator touched a stopped robot), DIR/frame.png "
                    "(the frame of the first moving collision on the left) and DIR/summary.json. "
                    "Without --motion or --operator the operator is the first of the first "
                    "--search test-split operators on which the first controller has a moving "
                    "collision and the last has none while completing --min-cycles cycles.")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output folder for episode.mp4, frame.png and summary.json")
    p.add_argument("--compare", default=",".join(DEFAULT_CONTROLLERS), metavar="SPECS",
                   help="comma-separated controller specs shown left to right, e.g. "
                        "full_speed,ssm,forecast_yield:threshold=0.25 (default %(default)s)")
    p.add_argument("--controller", metavar="SPEC",
                   help="record this one controller alone instead of --compare, e.g. "
                        "fixed_speed:0.5 or ppo:DIR")
    p.add_argument("--motion", metavar="SPEC",
                   help="operator motion spec, e.g. procedural:hammer:3 (default: the operator "
                        "rule, see --search)")
    p.add_argument("--operator", type=int, metavar="K",
                   help="show test-split operator K instead of the rule's choice")
    p.add_argument("--search", type=int, default=DemoConfig.search, metavar="N",
                   help="test-split operators the rule examines (default %(default)s)")
    p.add_argument("--min-cycles", type=int, default=DemoConfig.min_cycles, metavar="K",
                   help="cycles the last controller must complete on the chosen operator "
                        "(default %(default)s)")
    p.add_argument("--seconds", type=float, default=DemoConfig.seconds,
                   help="episode length in seconds of operator time (default %(default)s)")
    p.add_argument("--seed", type=int, default=DemoConfig.seed,
                   help="reset seed of every env (default %(default)s)")
    p.add_argument("--width", type=int, default=DemoConfig.width,
                   help="width of one panel in pixels (default %(default)s)")
    p.add_argument("--height", type=int, default=DemoConfig.height,
                   help="height of one panel in pixels (default %(default)s)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress lines or bars on stderr")
    p.set_defaults(func=_demo)
