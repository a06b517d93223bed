"""Benchmark the ruckig planner and the pick-and-place program; print the figures.

    python scripts/bench_planner.py [--cycles 3] [--repeats 3]

Reports the full-speed cycle time, the peak tool speed, and per-call times (median over the
calls, microseconds) of what the env calls every 40 ms step: ``advance(speed, 20)`` and
``preview`` at the detector's 25 times, with the speed held and with the speed changing every
step (a replan per step), best of ``--repeats`` runs; plus ruckig's ``update()`` per substep,
the alternative to ``calculate`` + ``Trajectory.at_time``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import ruckig

from hrc_env.planner import N_JOINTS, PlannerConfig
from hrc_env.task import RobotProgram

SUBSTEPS = 20
TIMES = 0.04 * np.arange(1, 26)


def _median_us(samples: list[float]) -> float:
    return float(np.median(samples) * 1e6)


def bench_program(program: RobotProgram, steps: int, speeds) -> dict[str, float]:
    """Drive the program like the env: advance then preview, ``speeds[k]`` at step k."""
    program.reset()
    adv, prev = [], []
    for k in range(steps):
        t0 = time.perf_counter()
        program.advance(speeds[k], SUBSTEPS)
        t1 = time.perf_counter()
        program.preview(TIMES)
        t2 = time.perf_counter()
        adv.append(t1 - t0)
        prev.append(t2 - t1)
    return {"advance_us": _median_us(adv), "advance_p95_us": float(np.percentile(adv, 95) * 1e6),
            "preview_us": _median_us(prev), "preview_p95_us": float(np.percentile(prev, 95) * 1e6)}


def bench_ruckig_update(program: RobotProgram, steps: int, read_outputs: bool) -> float:
    """ruckig's own online loop, update() per substep along the same segments (us per 20
    substeps); ``read_outputs`` also copies q, qd, qdd into an array as advance() must."""
    cfg: PlannerConfig = program.planner.config
    otg = ruckig.Ruckig(N_JOINTS, cfg.control_period)
    inp, out = ruckig.InputParameter(N_JOINTS), ruckig.OutputParameter(N_JOINTS)
    inp.max_velocity = cfg.nominal_velocity.tolist()
    inp.max_acceleration = list(cfg.max_acceleration)
    inp.max_jerk = list(cfg.max_jerk)
    inp.current_position = program.task.home.q.tolist()
    inp.current_velocity = inp.current_acceleration = [0.0] * N_JOINTS
    n = len(program.task.segments)
    segment = 0
    inp.target_position = program.task.segment_q(segment).tolist()
    calls = []
    for _ in range(steps):
        t0 = time.perf_counter()
        flat: list[float] = []
        for _ in range(SUBSTEPS):
            result = otg.update(inp, out)
            if read_outputs:
                flat.extend(out.new_position)
                flat.extend(out.new_velocity)
                flat.extend(out.new_acceleration)
            out.pass_to_input(inp)
            if result == ruckig.Result.Finished:
                segment = (segment + 1) % n
                inp.target_position = program.task.segment_q(segment).tolist()
        if read_outputs:
            np.fromiter(flat, float, len(flat)).reshape(SUBSTEPS, 3, N_JOINTS)
        calls.append(time.perf_counter() - t0)
    return _median_us(calls)


def tool_speed(program: RobotProgram) -> float:
    """Peak Cartesian tool-tip speed (m/s) over one full-speed cycle."""
    program.reset()
    steps = int(np.ceil(program.cycle_time / (SUBSTEPS * program.planner.config.control_period)))
    q = np.concatenate([program.advance(1.0, SUBSTEPS).q for _ in range(steps)])
    tip = program.task.robot.flange_pose(q)[:, :3, 3]
    return float(np.max(np.linalg.norm(np.diff(tip, axis=0), axis=1))
                 / program.planner.config.control_period)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=3, help="full-speed cycles per measurement")
    parser.add_argument("--repeats", type=int, default=3, help="repeats; the best median is shown")
    args = parser.parse_args()
    program = RobotProgram()
    steps = int(args.cycles * program.cycle_time / 0.04)
    print(f"cycle time at full speed: {program.cycle_time:.3f} s "
          f"({60 / program.cycle_time:.2f} cycles/min); segments "
          + ", ".join(f"{s.name} {d:.2f}" for s, d in zip(program.task.segments,
                                                          program.segment_durations)))
    print(f"peak tool-tip speed at full speed: {tool_speed(program):.3f} m/s")
    rng = np.random.default_rng(0)
    cases = {
        "speed 1.0 held": np.ones(steps),
        "speed changing every step": rng.uniform(0.2, 1.0, steps),
        "stop/resume every 0.5 s": np.where((np.arange(steps) // 12) % 2 == 0, 1.0, 0.0),
    }
    for name, speeds in cases.items():
        # The best of a few repeats: the machine is shared, so the least disturbed run counts.
        runs = [bench_program(program, steps, speeds) for _ in range(args.repeats)]
        r = {key: min(run[key] for run in runs) for key in runs[0]}
        print(f"{name:28s} advance(20): {r['advance_us']:6.1f} us (p95 {r['advance_p95_us']:6.1f})"
              f"   preview(25): {r['preview_us']:6.1f} us (p95 {r['preview_p95_us']:6.1f})")
    read = min(bench_ruckig_update(program, steps, True) for _ in range(args.repeats))
    bare = min(bench_ruckig_update(program, steps, False) for _ in range(args.repeats))
    print(f"alternative, ruckig update() x 20 substeps: {read:.1f} us with the outputs read "
          f"into an array, {bare:.1f} us bare")


if __name__ == "__main__":
    main()
