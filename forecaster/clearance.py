"""Clearance margins: how much closer the true operator can come to the robot than forecast.

The whole-pose radii of :mod:`forecaster.calibration` cover every joint's error at once and in
every direction. The shield needs less: that the operator is not truly closer to the robot than
the forecast says. This module scores a forecaster by exactly that. For a window and look-ahead
frame ``k`` the *clearance score* is

    ``d_forecast[k] - d_true[k]``

where ``d`` is the minimum limb x robot-capsule surface distance (m) at frame ``k``, with the
robot where a full-speed rollout of the cell puts it then (``chico-hrc`` env, ``safety="none"``,
the clip as operator). Errors of limbs far from the robot, and error components along the
robot's surface, do not count, so on the validation data the radius is several times smaller
than the whole-pose one at the same alpha (docs/results/clearance.md).

Only windows whose forecast comes within ``near_m`` of the robot at that frame score: those are
the checks where the margin decides anything (a conformal quantile conditional on an observed
event, the forecast distance, so the guarantee holds for that group). The radius is the
conformal quantile per kind of source (recorded clips, procedural operators) and the largest of
them, so that the many procedural windows do not outvote the few recorded ones; it is then made
non-decreasing in look-ahead and floored at 0. The shield inflates every limb by it
(``ShieldConfig(margins="clearance")``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from forecaster.errors import ForecasterError

#: Forecast distance (m) under which a window's frame scores: the shield's decisions turn on
#: margins of at most a few tenths of a metre.
DEFAULT_NEAR_M = 0.5
#: Frames between scored windows of a rollout (25 fps clips: every 80 ms).
DEFAULT_STRIDE = 2
#: Source kinds that get their own quantile (the radius is the largest).
KINDS = ("recorded", "procedural")


def source_kind(spec: str) -> str:
    """``"procedural"`` for a generated operator, ``"recorded"`` for every recorded clip (a
    spec string or a ``Motion``)."""
    return "procedural" if str(getattr(spec, "source", spec)).startswith("procedural") \
        else "recorded"


@dataclass(frozen=True)
class ClearanceScores:
    """Forecast and true clearances of many windows.

    Attributes:
        kind: ``(N,)`` source kind of each window (:data:`KINDS`).
        forecast: ``(N, H)`` minimum forecast-operator x robot distance per look-ahead frame, m.
        true: ``(N, H)`` the same for the true future operator, m.
        clips: clip specs, in rollout order.
    """

    kind: np.ndarray
    forecast: np.ndarray
    true: np.ndarray
    clips: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.kind)

    @property
    def scores(self) -> np.ndarray:
        """``(N, H)`` clearance scores ``forecast - true`` (m; positive: the operator came
        closer than forecast)."""
        return self.forecast - self.true


def rollout_scores(model, specs: Sequence[str], stride: int = DEFAULT_STRIDE,
                   seconds: float = 60.0, progress: bool = False,
                   sensor: Mapping[str, float] | None = None,
                   lost_frames: str = "restore") -> ClearanceScores:
    """Clearance scores of ``model`` on each clip of ``specs``: one full-speed rollout per clip
    (the env's default cell), windows every ``stride`` steps, all forecast in one batch per clip.
    The operators play as scripted (``OperatorConfig(turn_taking="scripted")``), as when the
    shipped calibration files were made, so the same command gives the same file.

    ``sensor`` (:class:`hrc_env.sensor.SensorConfig` fields): the model forecasts from the
    history as that sensor delivers it (late, noisy), scored against the true future, so the
    radii cover what the sensor adds to the forecast's error. Its lost frames are put back
    as the shield does (``lost_frames="restore"``, ``ShieldConfig.lost_frames``) or left
    repeated (``"hold"``).
    """
    import gymnasium as gym

    import hrc_env  # noqa: F401  registers the env
    from hrc_env.geometry import min_capsule_distance
    from hrc_env.skeleton import LIMB_RADII, limb_segments

    if stride < 1:
        raise ForecasterError(f"stride must be >= 1, got {stride}")
    specs = list(specs)
    if not specs:
        raise ForecasterError("no clips to roll out")
    items = specs
    if progress:
        from tqdm.auto import tqdm

        items = tqdm(specs, desc="rollouts", unit="clip", leave=False)
    kinds, forecasts, trues = [], [], []
    env = None
    full = np.ones(1, np.float32)
    for i, spec in enumerate(items):
        if env is None:
            env = gym.make("hrc_env:CHICO-HRC-v0", safety="none", motion=spec,
                           operator={"turn_taking": "scripted"},
                           sensor=dict(sensor or {})).unwrapped
            horizon, history = env.config.horizon, env.config.history
        env.reset(seed=i, options={"motion": spec})
        caps = [env.scene.robot_capsules().copy()]
        seen = [env.operator_past()]  # the history the robot has at each step
        delivered = [env.sensor.delivered(history)]  # and which frames were lost
        for _ in range(int(round(seconds / env.config.frame_dt))):
            _, _, terminated, truncated, _ = env.step(full)
            caps.append(env.scene.robot_capsules().copy())
            seen.append(env.operator_past())
            delivered.append(env.sensor.delivered(history))
            if terminated or truncated:
                break
        starts = np.arange(0, len(caps) - horizon, stride)
        if not len(starts):
            continue
        pos = env.operator.trajectory()  # the frames as played, step by step
        t = starts + history - 1
        past = np.stack([seen[s] for s in starts])
        true = pos[t[:, None] + np.arange(1, horizon + 1)]
        robot = np.asarray(caps)[starts[:, None] + np.arange(1, horizon + 1)]
        stale, kept = None, np.stack([delivered[s] for s in starts])
        if lost_frames == "restore" and not kept.all():
            from hrc_env.sensor import read_ahead, restore_lost

            past, stale = restore_lost(past, kept)
        pred = np.asarray(model.predict(past), dtype=np.float64)
        if stale is not None and stale.any():
            pred = read_ahead(pred, stale)
        if pred.shape != true.shape or not np.isfinite(pred).all():
            raise ForecasterError(f"forecaster returned {pred.shape} (finite: "
                                  f"{bool(np.isfinite(pred).all())}) for "
                                  f"{getattr(spec, 'source', spec)!r}, expected "
                                  f"{true.shape} finite poses")
        radii = env.robot.capsule_radii
        forecasts.append(min_capsule_distance(limb_segments(pred), LIMB_RADII, robot,
                                              radii).distance)
        trues.append(min_capsule_distance(limb_segments(true), LIMB_RADII, robot,
                                          radii).distance)
        kinds.append(np.full(len(starts), source_kind(spec)))
    if env is not None:
        env.close()
    if not kinds:
        raise ForecasterError(f"no clip of {len(specs)} is long enough for a window")
    return ClearanceScores(np.concatenate(kinds), np.concatenate(forecasts),
                           np.concatenate(trues), tuple(getattr(s, "source", s) for s in specs))


def clearance_radii(scores: ClearanceScores, alphas: Sequence[float],
                    near_m: float = DEFAULT_NEAR_M) -> np.ndarray:
    """``(A, H)`` clearance radii (m): per alpha and frame, the largest over source kinds of the
    split-conformal quantile of the scores of windows forecast within ``near_m``; then
    non-decreasing in look-ahead, floored at 0.

    Raises:
        ForecasterError: a kind with too few near windows for an alpha (the conformal rank
            would exceed the count: the quantile is unbounded).
    """
    from forecaster.calibration import conformal_rank

    if not (np.isfinite(near_m) and near_m > 0):
        raise ForecasterError(f"near_m must be a distance > 0 m, got {near_m!r}")
    s = scores.scores
    near = scores.forecast < near_m
    out = np.zeros((len(alphas), s.shape[1]))
    for kind in sorted(set(scores.kind.tolist())):
        sel = scores.kind == kind
        for k in range(s.shape[1]):
            col = np.sort(s[sel & near[:, k], k])
            for a, alpha in enumerate(alphas):
                rank = conformal_rank(len(col), alpha)
                if rank > len(col):
                    raise ForecasterError(
                        f"{len(col)} {kind} windows within {near_m} m at frame {k + 1} are too "
                        f"few for alpha {alpha} (need {rank}); add clips or raise alpha")
                out[a, k] = max(out[a, k], col[rank - 1])
    return np.maximum.accumulate(np.maximum(out, 0.0), axis=1)


def clearance_coverage(scores: ClearanceScores, radii: np.ndarray, alphas: Sequence[float],
                       near_m: float = DEFAULT_NEAR_M) -> dict:
    """Per source kind (and "ALL"), alpha and frame, the fraction of near windows whose true
    clearance is at least the forecast one minus the radius, next to the target 1 - alpha."""
    s = scores.scores
    near = scores.forecast < near_m
    report: dict[str, dict] = {}
    for kind in sorted(set(scores.kind.tolist())) + ["ALL"]:
        sel = (scores.kind == kind) if kind != "ALL" else np.ones(len(scores), bool)
        m = sel[:, None] & near
        per_alpha = {}
        for a, alpha in enumerate(alphas):
            ok = (s <= radii[a] + 1e-12) & m
            with np.errstate(invalid="ignore", divide="ignore"):
                frac = ok.sum(0) / m.sum(0)
            per_alpha[f"{alpha:g}"] = {
                "target": round(1.0 - alpha, 6),
                "covered": [None if not np.isfinite(x) else round(float(x), 5) for x in frac],
                "radius_m": [round(float(x), 5) for x in radii[a]],
            }
        report[kind] = {"windows": int(sel.sum()), "near_windows": [int(x) for x in m.sum(0)],
                        "per_alpha": per_alpha}
    return {"near_m": near_m, "alphas": list(map(float, alphas)), "sources": report}
