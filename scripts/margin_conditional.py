"""How much do observed-motion (locally weighted) margins shrink the forecast margins? Prints
the figures of docs/results/margins.md.

    python scripts/margin_conditional.py [--checkpoint sesgcn] [--episodes 3 --calibration F]

1. The forecast's whole-body error quantile per bin of the operator's observed body speed
   (largest joint speed over the last 3 frames), on the validation windows of the shipped
   calibration (recorded validation clips and 40 validation procedural operators).
2. The whole-body radius at alpha 0.1 (0.2 / 0.4 s) and 0.5 (0.6 / 0.8 s) per scale form:
   mean and median over the procedural validation windows, next to the fixed radius.
3. With ``--episodes N --calibration F`` (a scaled calibration file): N validation operators
   under the verified shield with ``margins="adaptive"``; the adaptive whole-body radius at
   0.4 s in steps where the shield lets the request run and in steps where it intervenes.
4. With ``--bench STEPS --calibration F``: env steps/s (one core) with ``safety="forecast"``,
   margins fixed and adaptive from the same file, alternating three times in one process, and
   the ratio (adaptive / fixed).
"""

from __future__ import annotations

import argparse

import numpy as np

from forecaster import calibration as C

DATA = ["../shared/motion/human-robot-animations", "../shared/motion/cmu-mocap-subject62",
        "operators:validation:40"]
FORMS = [C.Scale("speed", "max", 0.2, 3), C.Scale("speed", "mean", 0.4, 9),
         C.Scale("speed", "max", 0.05, 1), C.Scale("speed", "max", 0.1, 9),
         C.Scale("speed", "joint", 0.2, 3), C.Scale("displacement", "max", 0.2, 3),
         C.Scale("displacement", "mean", 0.1, 3)]


def offline(checkpoint: str) -> None:
    specs = [s for s in C.expand_data(DATA) if C.data_role(s) == "val"]
    windows = C.load_windows(specs)
    model, label = C.resolve_forecaster(checkpoint)
    pred = C.predict_batched(model, windows.past)
    dt = 0.04
    err = np.where(windows.mask, np.linalg.norm(pred - windows.future, axis=-1), 0.0)
    whole = err.max(axis=2)  # (N, T)
    speed = np.linalg.norm(windows.past[:, -1] - windows.past[:, -4], axis=-1).max(1) / (3 * dt)
    print(f"{label}: {len(pred)} validation windows")
    print("\n1. 90 % quantile of the whole-body error (m) by observed body speed")
    print(f"{'body speed, m/s':>18}{'windows':>9}{'0.2 s':>8}{'0.4 s':>8}{'1.0 s':>8}")
    for lo, hi in ((0, 0.1), (0.1, 0.3), (0.3, 0.6), (0.6, 1.0), (1.0, 2.0), (2.0, np.inf),
                   (0, np.inf)):
        sel = (speed >= lo) & (speed < hi)
        q = np.quantile(whole[sel], 0.9, axis=0)
        print(f"{f'[{lo:g}, {hi:g})':>18}{int(sel.sum()):>9}" + "".join(
            f"{q[k]:>8.3f}" for k in (4, 9, 24)))
    source = np.array([c.source for c in windows.clips])[windows.clip]
    proc = source == "procedural"
    groups = C.GROUPINGS["all"]
    print("\n2. whole-body radius (m) on the procedural validation windows: mean / median")
    print(f"{'scale':>34}{'a0.1 0.2 s':>14}{'a0.1 0.4 s':>14}{'a0.5 0.6 s':>14}"
          f"{'a0.5 0.8 s':>14}")
    scores, valid = C.group_scores(pred, windows.future, windows.mask, groups)
    fixed = C.conformal_radii(scores, (0.1, 0.5), valid)[:, 0]  # (2, T)
    cells = [f"{fixed[a, k]:.3f} / {fixed[a, k]:.3f}" for a, k in ((0, 4), (0, 9), (1, 14),
                                                                   (1, 19))]
    print(f"{'fixed (unconditional)':>34}" + "".join(f"{c:>14}" for c in cells))
    for form in FORMS:
        q = C.scaled_radii(form, windows, pred, groups, (0.1, 0.5), dt=dt)[:, 0]  # (2, T)
        sigma = form.sigma(windows.past[proc], pred[proc], dt)  # (n, T, 15)
        cells = []
        for a, k in ((0, 4), (0, 9), (1, 14), (1, 19)):
            r = q[a, k] * sigma[:, k].max(axis=1)
            cells.append(f"{r.mean():.3f} / {np.median(r):.3f}")
        name = f"{form.kind}/{form.reduce} u={form.floor_mps:g} m={form.frames}"
        print(f"{name:>34}" + "".join(f"{c:>14}" for c in cells))


def in_episode(calibration: str, episodes: int) -> None:
    from agents.wrappers import split_motion
    from hrc_env.env import ChicoHRCEnv
    from hrc_env.safety.layer import ForecastSafety
    from hrc_env.safety.shield import ShieldConfig

    print(f"\n3. adaptive whole-body radius at 0.4 s (m) while nominal / while intervening "
          f"({calibration})")
    for op in range(episodes):
        env = ChicoHRCEnv(motion=split_motion("validation", op), safety="forecast",
                          forecaster="sesgcn",
                          shield=ShieldConfig(margins="adaptive", calibration=calibration))
        env.reset(seed=0)
        layer = next(v for v in vars(env).values() if isinstance(v, ForecastSafety))
        model, radii = layer.margin_model, []

        def logged(past, pred, model=model, radii=radii):
            out = model(past, pred)
            radii.append(float(out[0, 9].max()))
            return out

        layer.margin_model = logged
        modes = []
        while True:
            _, _, term, trunc, info = env.step(np.ones(1, np.float32))
            modes.append(info["safety_mode"])
            if term or trunc:
                break
        env.close()
        n = min(len(radii), len(modes))
        r, nominal = np.array(radii[:n]), np.array(modes[:n]) == "nominal"
        print(f"operator {op}: {n} steps, nominal {nominal.mean():.2f}; radius nominal mean "
              f"{r[nominal].mean():.3f} median {np.median(r[nominal]):.3f}; intervening mean "
              f"{r[~nominal].mean():.3f} median {np.median(r[~nominal]):.3f}")


def bench(calibration: str, steps: int) -> None:
    import time

    import torch

    from hrc_env.env import ChicoHRCEnv
    from hrc_env.safety.shield import ShieldConfig

    torch.set_num_threads(1)
    rates: dict[str, list[float]] = {"fixed": [], "adaptive": []}
    for _ in range(3):
        for margins in rates:
            env = ChicoHRCEnv(motion="procedural:span_light:0", safety="forecast",
                              forecaster="sesgcn",
                              shield=ShieldConfig(margins=margins, calibration=calibration))
            env.reset(seed=0)
            for _ in range(50):
                env.step(np.ones(1, np.float32))
            t0 = time.perf_counter()
            for _ in range(steps):
                _, _, term, trunc, _ = env.step(np.ones(1, np.float32))
                if term or trunc:
                    env.reset()
            rates[margins].append(steps / (time.perf_counter() - t0))
            env.close()
    best = {k: max(v) for k, v in rates.items()}
    print(f"\n4. env steps/s, best of 3: fixed {best['fixed']:.0f}, adaptive "
          f"{best['adaptive']:.0f}, ratio {best['adaptive'] / best['fixed']:.3f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", default="sesgcn")
    p.add_argument("--episodes", type=int, default=0)
    p.add_argument("--calibration", default=None)
    p.add_argument("--bench", type=int, default=0, metavar="STEPS")
    p.add_argument("--skip-offline", action="store_true", help="only parts 3 and 4")
    args = p.parse_args()
    if (args.episodes or args.bench) and not args.calibration:
        p.error("--episodes and --bench need --calibration (a file made with --scale)")
    if not args.skip_offline:
        offline(args.checkpoint)
    if args.episodes:
        in_episode(args.calibration, args.episodes)
    if args.bench:
        bench(args.calibration, args.bench)


if __name__ == "__main__":
    main()
