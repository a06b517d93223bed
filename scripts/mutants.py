"""Mutation check of the safety-critical code: apply one small bug at a time, run the tests that
should catch it, and report whether they did (KILLED) or stayed green (SURVIVED).

    python scripts/mutants.py            # every mutant, JSON lines; about 10 min on one core
    python scripts/mutants.py 3 7        # only these
    python scripts/mutants.py --list

Each mutant is a one-place text replacement in a source file; the file is restored afterwards
(also on Ctrl-C). A mutant that survives marks behaviour no test asserts: add the test, then
watch this mutant go red. ``docs/results/mutants.md`` has the last run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SHIELD = "tests/test_failsafe.py tests/test_shield.py tests/test_env.py tests/test_vector.py"
ENV = "tests/test_failsafe.py tests/test_env.py tests/test_contact.py"
AGENTS = "tests/test_agents_controllers.py tests/test_agents_curves.py tests/test_agents_sweeps.py"
MARGINS = "tests/test_clearance.py tests/test_failsafe.py tests/test_forecaster_calibration.py"


@dataclass(frozen=True)
class Mutant:
    """One bug: ``old`` (found exactly once in ``path``) replaced by ``new``; ``tests``, the
    pytest files that should go red; ``what``, the bug in words."""

    path: str
    old: str
    new: str
    tests: str
    what: str


MUTANTS = [
    Mutant(
        'hrc_env/safety/failsafe.py',
        'if first.clearance[0] > 0.0 and first.settle[0] > 0.0:',
        'if first.clearance[0] > 0.0:',
        SHIELD,
        'the request runs without its settle check'),
    Mutant(
        'hrc_env/safety/failsafe.py',
        'for i in range(ns):  # fastest slowed request first',
        'for i in reversed(range(ns)):  # fastest slowed request first',
        SHIELD,
        'the slowest clear slowed request runs'),
    Mutant(
        'hrc_env/safety/failsafe.py',
        'if braking_clear and verdict.parked[ns] > 0.0:',
        'if braking_clear:',
        SHIELD,
        'braking is chosen though its rest is touched'),
    Mutant(
        'hrc_env/safety/failsafe.py',
        '                k = int(good[0])',
        '                k = int(good[-1])',
        SHIELD,
        'the farthest clear back-off is chosen'),
    Mutant(
        'hrc_env/safety/failsafe.py',
        'if back.clearance[0] > 0.0 and back.settle[0] > 0.0:',
        'if back.clearance[0] > 0.0:',
        SHIELD,
        'an agent back-off runs without its settle check'),
    Mutant(
        'hrc_env/sensor.py',
        'return int(math.ceil(latency_s / frame_dt - 1e-9))',
        'return int(math.floor(latency_s / frame_dt + 1e-9))',
        'tests/test_sensor.py',
        'latency rounded down'),
    Mutant(
        'forecaster/augment.py',
        'past = past + rng.normal(0.0, offset_m, (n, 1) + past.shape[2:]).astype(np.float32)',
        'past = past + rng.normal(0.0, offset_m, past.shape).astype(np.float32)',
        'tests/test_forecaster_augment.py tests/test_forecaster_cli.py',
        'joint offsets drawn per frame'),
    Mutant(
        'hrc_env/safety/failsafe.py',
        '        if index[k] >= 0:\n            program.path.truncate(int(index[k]))\n',
        '',
        SHIELD,
        'a chosen back-off leaves the path memory whole'),
    Mutant(
        'hrc_env/env.py',
        'return frame > 0 and bool(np.max(np.abs(self.scene.robot_qd[:frame])) > _MOVING_SPEED)',
        'return frame > 0 and bool(np.max(np.abs(self.scene.robot_qd)) > _MOVING_SPEED)',
        ENV,
        "any joint's speed makes a contact moving"),
    Mutant(
        'hrc_env/env.py',
        '            if self._time_since_contact > cfg.protective_stop_s:',
        '            if self._time_since_contact >= 0.0:',
        ENV,
        'every contact frame is a new collision event'),
    Mutant(
        'forecaster/calibration.py',
        '    return int(math.ceil((n + 1) * (1.0 - alpha) - 1e-9))',
        '    return int(math.ceil(n * (1.0 - alpha) - 1e-9))',
        'tests/test_forecaster_calibration.py tests/test_clearance.py',
        'the conformal rank without the +1'),
    Mutant(
        'forecaster/calibration.py',
        '        if (table < 0).any():',
        '        if False:',
        'tests/test_forecaster_calibration.py tests/test_hostile_inputs.py',
        'negative radii accepted'),
    Mutant(
        'hrc_env/safety/detector.py',
        '        frame = int(below[0]) if alarm else int(per_frame.argmin())',
        '        frame = int(per_frame.argmin())',
        'tests/test_detector.py tests/test_eval_collisions.py tests/test_failsafe.py',
        'the alarm frame is the closest frame, not the first below threshold'),
    Mutant(
        'hrc_env/safety/detector.py',
        '            time_to_collision=(frame + 1) * cfg.dt if alarm else float("inf"),',
        '            time_to_collision=frame * cfg.dt if alarm else float("inf"),',
        'tests/test_detector.py tests/test_eval_collisions.py tests/test_failsafe.py',
        'time to collision one frame early'),
    Mutant(
        'hrc_env/sensor.py',
        '        return np.maximum(np.arange(end - history, end), 0) % len(self._ring)',
        '        return np.maximum(np.arange(end - history + 1, end + 1), 0) % len(self._ring)',
        'tests/test_sensor.py tests/test_env.py',
        'the sensor delivers one frame too new'),
    Mutant(
        'hrc_env/env.py',
        '        if rc.cost_moving_only and not self._robot_moving():',
        '        if rc.cost_moving_only and self._robot_moving():',
        ENV,
        'cost_moving_only inverted'),
    Mutant(
        'hrc_env/env.py',
        ('        cost_near = float((not contact) and self._separation.distance < rc.near_contac'
         't_distance)'),
        '        cost_near = float(self._separation.distance < rc.near_contact_distance)',
        ENV,
        'a contact is also a near miss'),
    Mutant(
        'agents/wrappers.py',
        ('            options["motion"] = f"procedural:{action}:{int(self._rng.integers(*self.sp'
         'lit_range))}"'),
        '            options["motion"] = f"procedural:{action}:{int(self._rng.integers(0, 100))}"',
        AGENTS,
        'ProceduralSplit draws seeds outside its split'),
    Mutant(
        'agents/wrappers.py',
        ('    return f"procedural:{actions[int(rng.integers(len(actions)))]}:{int(rng.integers(l'
         'ow, high))}"'),
        ('    return f"procedural:{actions[int(rng.integers(len(actions)))]}:{int(rng.integers(0'
         ', high))}"'),
        AGENTS,
        'split_motion draws from 0'),
    Mutant(
        'hrc_env/sensor.py',
        '    return np.minimum(np.arange(horizon) + lag, horizon - 1)',
        '    return np.minimum(np.arange(horizon), horizon - 1)',
        MARGINS + ' tests/test_sensor.py',
        'no latency shift of the forecast'),
    Mutant(
        'hrc_env/safety/layer.py',
        '            shield_cfg, name, cfg.horizon, cfg.frame_dt)) for name in members]',
        '            shield_cfg, name, cfg.horizon, cfg.frame_dt)[::-1]) for name in members]',
        MARGINS + ' tests/test_sensor.py',
        'moving and parked margins swapped'),
    Mutant(
        'agents/policy.py',
        '        if structure != self.metadata.observation_structure:',
        '        if False:',
        'tests/test_agents_ppo.py tests/test_hostile_inputs.py',
        'no observation-layout check'),
    Mutant(
        'agents/policy.py',
        '        if mode is not None and mode != expected:',
        '        if False:',
        'tests/test_agents_ppo.py tests/test_hostile_inputs.py',
        'no action-mode check'),
    Mutant(
        'agents/policy.py',
        '        with np.load(file, allow_pickle=False) as archive:',
        '        with np.load(file, allow_pickle=True) as archive:',
        'tests/test_agents_ppo.py tests/test_hostile_inputs.py',
        'policy statistics unpickled'),
    Mutant(
        'hrc_env/motion/chico.py',
        'MM = 1e-3',
        'MM = 1e-2',
        'tests/test_motion_chico.py',
        'CHICO in centimetres'),
    Mutant(
        'hrc_env/motion/chico.py',
        ('    return Motion(place.apply(human), valid, CHICO_FPS, f"chico:{path}", action,\n    '
         '              place.apply(robot), metadata)'),
        ('    return Motion(place.apply(human), valid, CHICO_FPS, f"chico:{path}", action,\n    '
         '              robot, metadata)'),
        'tests/test_motion_chico.py tests/test_eval_collisions.py',
        'CHICO robot points left unplaced'),
    Mutant(
        'agents/curves.py',
        '    if torn and rows:\n        rows.pop()',
        '    if False:\n        rows.pop()',
        AGENTS,
        'a torn last episodes.csv row kept'),
    Mutant(
        'agents/curves.py',
        ('    changed = [k for k in mine if stored.get(k) != mine[k]] if isinstance(stored, dict'
         ') \\\n        else list(mine)'),
        '    changed = []',
        AGENTS,
        'a resume of a different sweep accepted'),
    Mutant(
        'hrc_env/vector.py',
        ('            if len(pairs) == num_envs and array.dtype != object:  # every env: one ass'
         'ignment'),
        '            if array.dtype != object:  # every env: one assignment',
        'tests/test_vector.py',
        'partial info keys assigned to every env'),
    Mutant(
        'hrc_env/vector.py',
        '        self._autoreset_envs = np.logical_or(self._terminations, self._truncations)',
        '        self._autoreset_envs = self._terminations.copy()',
        'tests/test_vector.py tests/test_sharded_vec_env.py',
        'truncation does not autoreset'),
    Mutant(
        'hrc_env/safety/layer.py',
        '        return tuple(found.clearance_margins(a) for a in alphas)',
        '        return tuple(found.clearance_margins(a) for a in alphas[::-1])',
        MARGINS + ' tests/test_sensor.py',
        'clearance margins at the swapped alphas'),
    Mutant(
        'hrc_env/safety/layer.py',
        '            return tuple(found.limb_margins(a) for a in alphas)',
        '            return tuple(found.limb_margins(alphas[0]) for a in alphas)',
        MARGINS + ' tests/test_sensor.py',
        'fixed parked margins at alpha'),
    Mutant(
        'hrc_env/task.py',
        '        self._progress = max(self._progress, value)',
        '        self._progress = value',
        'tests/test_task.py tests/test_failsafe.py tests/test_env.py',
        'cycle progress can decrease'),
    Mutant(
        'hrc_env/motion/expmap.py',
        '    if table.size != len(rows) * ROW_VALUES or not np.all(np.isfinite(table)):',
        '    if table.size != len(rows) * ROW_VALUES:',
        'tests/test_motion_expmap.py tests/test_hostile_inputs.py',
        'non-finite expmap cells accepted'),
    Mutant(
        'hrc_env/motion/expmap.py',
        '            rotations[:, j] = local[:, j] @ r_parent',
        '            rotations[:, j] = r_parent @ local[:, j]',
        'tests/test_motion_expmap.py',
        'expmap rotations composed the wrong way'),
    Mutant(
        'hrc_env/safety/ssm.py',
        '        far = np.maximum(cfg.human_speed_far * human_time + fixed, cfg.near_distance)',
        '        far = cfg.human_speed_far * human_time + fixed',
        'tests/test_ssm.py',
        'SSM far-field distance not floored at 0.5 m (ISO 13855)'),
    Mutant(
        'hrc_env/safety/ssm.py',
        '        human_time = cfg.reaction_time + t_s',
        '        human_time = t_s',
        'tests/test_ssm.py',
        "SSM operator travel without the robot's reaction time"),
    Mutant(
        'hrc_env/contact.py',
        '    v = np.maximum(np.asarray(closing_speed, dtype=np.float64), 0.0)',
        '    v = np.abs(np.asarray(closing_speed, dtype=np.float64))',
        'tests/test_contact.py tests/test_pfl.py',
        'separating contacts transfer energy'),
    Mutant(
        'hrc_env/contact.py',
        '    return 1.0 / (1.0 / m_h + 1.0 / m_r)',
        '    return 1.0 / (1.0 / m_h)',
        'tests/test_contact.py tests/test_pfl.py',
        'the reduced mass is the human mass'),
    Mutant(
        'hrc_env/planner.py',
        '        inp.max_jerk = list(jerk)',
        '        inp.max_jerk = [10.0 * j for j in jerk]',
        'tests/test_planner.py tests/test_failsafe.py',
        'the planner plans with ten times the jerk limit'),
    Mutant(
        'hrc_env/sensor.py',
        '            seen = frame + self._offset',
        '            seen = frame + 0.0',
        'tests/test_sensor.py',
        "the sensor's joint offsets are not applied"),
    Mutant(
        'hrc_env/sensor.py',
        '        if lost and not first:',
        '        if False:',
        'tests/test_sensor.py',
        'the sensor loses no frame'),
    Mutant(
        'hrc_env/safety/detector.py',
        '    if not np.isfinite(arr).all():\n        frame, joint',
        '    if False:\n        frame, joint',
        'tests/test_shield.py tests/test_env_robust.py tests/test_detector.py',
        'a NaN forecast reaches the shield instead of stopping the robot'),
    Mutant(
        'forecaster/models.py',
        "        return [((torch.tanh(g.temporal).abs() > threshold).float(),",
        "        return [((torch.tanh(g.temporal).abs() >= 0).float(),",
        'tests/test_forecaster_models.py tests/test_forecaster_train.py',
        "SeS-GCN's temporal masks keep every weight"),
    Mutant(
        'hrc_env/env.py',
        '            speed = min(-requested, command.speed_cap)',
        '            speed = -requested',
        'tests/test_failsafe.py tests/test_env.py tests/test_shield.py',
        "an agent's back-off ignores the safety layer's speed cap"),
    Mutant(
        'hrc_env/env.py',
        '        speed = min(requested, command.speed_cap)',
        '        speed = requested',
        'tests/test_failsafe.py tests/test_env.py tests/test_shield.py',
        "the request ignores the safety layer's speed cap"),
    Mutant(
        'hrc_env/env.py',
        '            self.program.retreat(command.retreat_q, command.speed_cap)',
        '            pass',
        'tests/test_failsafe.py tests/test_env.py',
        "the shield's back-off is not executed"),
    Mutant(
        'forecaster/calibration.py',
        '                "covered": [round(float(x), 5) for x in ins.all(axis=1).mean(0)],',
        '                "covered": [round(float(x), 5) for x in ins.any(axis=1).mean(0)],',
        'tests/test_forecaster_calibration.py tests/test_clearance.py',
        'coverage counts a window covered if any joint group is'),
    Mutant(
        'forecaster/gated.py',
        '        jittery = observed_jitter(past) > self.config.threshold_m',
        '        jittery = observed_jitter(past) < self.config.threshold_m',
        'tests/test_forecaster_gated.py',
        'the gate sends steady histories to the noisy-view net'),
    Mutant(
        'forecaster/gated.py',
        '        out[jittery] = self.noisy.predict(past[jittery])',
        '        out[jittery] = self.exact.predict(past[jittery])',
        'tests/test_forecaster_gated.py',
        'in a mixed batch the jittery windows get the exact net'),
    Mutant(
        'forecaster/gated.py',
        '    k = squared.shape[1] // 2',
        '    k = squared.shape[1] // 4',
        'tests/test_forecaster_gated.py',
        'the jitter is a lower quartile, not the median'),
    Mutant(
        'hrc_env/safety/layer.py',
        '        return self.noisy if observed_jitter(past[None])[0] > self.threshold_m else None',
        '        return None',
        'tests/test_forecaster_gated.py',
        "the noisy-view net's forecasts get the exact net's margins"),
    Mutant(
        'hrc_env/sensor.py',
        '            src = p - k if p >= k else 0\n            for j in range(v):',
        '            src = p\n            for j in range(v):',
        'tests/test_sensor.py',
        "a stale history is forecast as if its repeated newest frames were current"),
    Mutant(
        'hrc_env/safety/layer.py',
        '            if checked.stale:  # the forecast was read ahead: its margins too',
        '            if False:  # the forecast was read ahead: its margins too',
        'tests/test_sensor.py',
        "a forecast read ahead keeps the margins of the frames it no longer stands for"),
    Mutant(
        'hrc_env/env.py',
        '        if self.sensor.config.dropout or self.sensor.config.occlusion:  # what it lost',
        '        if False:  # what it lost',
        'tests/test_sensor.py',
        "the env does not tell the shield which frames the sensor lost"),
    Mutant(
        'hrc_env/safety/layer.py',
        '                if stale.any():\n                    raw = read_ahead(raw, stale)',
        '                pass',
        'tests/test_vector.py',
        "the vector env's batched forecast is not read ahead for stale histories"),
    Mutant(
        'agents/distributed.py',
        '    remote = ray.remote(num_cpus=num_cpus, max_retries=retries,',
        '    remote = ray.remote(num_cpus=num_cpus, max_retries=0,',
        'tests/test_agents_sweeps.py',
        "a Ray task that fails once is not retried"),
    Mutant(
        'agents/distributed.py',
        '                    yield Outcome(job, error=_describe(exc))',
        '                    continue',
        'tests/test_agents_sweeps.py',
        "a Ray task that keeps failing is dropped without a report"),
    Mutant(
        'agents/curves.py',
        '    torn = not text.endswith("\\n")  # every finished row ends its line',
        '    torn = False  # every finished row ends its line',
        'tests/test_agents_sweeps.py',
        "a resume keeps the torn last row of a sweep killed mid-write"),
    Mutant(
        'hrc_env/sensor.py',
        '                self._fresh[i] = ~self._hidden',
        '                self._fresh[i] = True',
        'tests/test_sensor.py',
        "the sensor does not flag the joints it hides"),
    Mutant(
        'hrc_env/sensor.py',
        '        if carry:',
        '        if False:',
        'tests/test_sensor.py',
        "a joint still hidden stays where it was last seen instead of moving with its parent"),
    Mutant(
        'hrc_env/sensor.py',
        '                        f = before[src, j] + k',
        '                        f = before[src, j]',
        'tests/test_sensor.py',
        "a hidden joint of a stale history is carried from the wrong frame"),
]


def run(index: int, mutant: Mutant, python: str) -> dict:
    path = ROOT / mutant.path
    source = path.read_text()
    if source.count(mutant.old) != 1:
        return {"mutant": index, "result": "STALE", "what": mutant.what,
                "why": f"the text to replace is not found once in {mutant.path}"}
    path.write_text(source.replace(mutant.old, mutant.new))
    try:
        done = subprocess.run([python, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                               *mutant.tests.split()], cwd=ROOT, capture_output=True, text=True,
                              env={**os.environ, "MUJOCO_GL": "egl"})
    finally:
        path.write_text(source)
    tail = done.stdout.strip().splitlines()[-1:] or [done.stderr.strip()[-200:]]
    return {"mutant": index, "result": "KILLED" if done.returncode else "SURVIVED",
            "what": mutant.what, "file": mutant.path, "pytest": tail[0]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("indices", nargs="*", type=int, help="mutants to run (default: all)")
    parser.add_argument("--list", action="store_true", help="list the mutants and exit")
    parser.add_argument("--python", default=sys.executable, help="interpreter that runs pytest")
    args = parser.parse_args()
    if args.list:
        for i, m in enumerate(MUTANTS):
            print(f"{i:3d}  {m.path}: {m.what}")
        return 0
    bad = [i for i in args.indices if not 0 <= i < len(MUTANTS)]
    if bad:
        parser.error(f"no mutants {bad}; there are {len(MUTANTS)} (0-{len(MUTANTS) - 1})")
    survived = 0
    for i in args.indices or range(len(MUTANTS)):
        result = run(i, MUTANTS[i], args.python)
        survived += result["result"] != "KILLED"
        print(json.dumps(result), flush=True)
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
