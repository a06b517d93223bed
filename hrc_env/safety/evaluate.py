"""The collision-detection benchmark of the CHICO paper (Sec. 5.3, Table 4), on any motion data.

Protocol: cut every motion into windows of 10 observed + 25 future frames with stride 10; a
window is *positive* when, in its 25 true future frames, some operator limb comes within 13 cm of
the robot, whose motion is known; it is *predicted positive* when the forecast from its 10
observed frames does. Precision, recall and F1 follow per forecaster and per source.

The robot is:

* for recorded or generated operators without a robot (``procedural``, ``vicon``, ``bvh``): the
  scripted pick-and-place (:class:`hrc_env.task.RobotProgram`) at full speed from its start, not
  affected by the operator, as capsules of the chosen ``geometry`` (default: the paper's 8 cm);
* for CHICO recordings: the recorded 9-point chain (``Motion.robot_points``) as 8 cm capsules,
  as in the paper.

Limbs with a joint the source did not measure in a window (``Motion.valid``, e.g. the Vicon clips'
filled-in legs) are left out of that window, for the truth and the forecast alike. Forecasts are
batched over windows and distances vectorised over windows, frames, limbs and links.
"""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import forecaster
from forecaster import ForecasterError, registry
from hrc_env.errors import ConfigError, MotionError, choices
from hrc_env.geometry import capsule_axes, closest_capsule_pairs
from hrc_env.motion import Motion, expand, load
from hrc_env.motion.base import read_only
from hrc_env.robot import CHICO_LINK_RADIUS, GEOMETRIES, Iiwa14
from hrc_env.safety.detector import (
    CHICO_CHAIN_POINTS,
    chain_capsules,
    limb_link_distances,
    validate_forecast_batch,
)
from hrc_env.skeleton import LIMB_JOINTS, LIMB_RADII, NUM_LIMBS, limb_axes

#: Forecasters the benchmark knows (``forecaster.registry.NAMES``); ``oracle`` forecasts the
#: true future (the ceiling).
FORECASTERS = registry.NAMES
#: Learnt forecasters: they need trained weights (shipped, or a checkpoint).
LEARNT = registry.LEARNT
#: Default operators: every procedural action, two operators each, 60 s per clip. Seeds 100 and
#: 101 are people (a seed fixes the operator's build) that the forecaster's training runs
#: (seeds 0, 1, ...) do not see, so learnt models are scored on unseen operators.
DEFAULT_DATA: tuple[str, ...] = tuple(
    f"procedural:{action}:{seed}"
    for action in ("hammer", "lift", "place-hp", "place-lp", "polish", "span_heavy", "span_light")
    for seed in (100, 101)
)
#: Row name of the pooled result over every source.
ALL_SOURCES = "all"
#: Roles of the forecaster's default data split (``forecaster.data.split_role``).
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class CollisionEvalConfig:
    """Protocol and budget of the benchmark (paper defaults)."""

    threshold: float = 0.13
    """Collision distance between limb and robot surfaces, m (paper: 13 cm)."""
    margin_rate: float = 0.0
    """The detector's extra margin per second of look-ahead, m/s (``DetectorConfig``): forecast
    frame ``k`` alarms below ``threshold + margin_rate * (k + 1) / fps``; the ground truth
    always uses ``threshold``. 0: the paper's protocol."""
    observed: int = 10
    """Observed frames per window (400 ms)."""
    horizon: int = 25
    """Forecast frames per window (1 s)."""
    stride: int = 10
    """Frames between window starts (paper: 10)."""
    geometry: str = "chico"
    """Capsules of the scripted robot: ``"chico"`` (paper: 8 cm on the joint chain) or
    ``"robot"`` (the iiwa's own link capsules). CHICO recordings always use their chain."""
    limit: int | None = None
    """At most this many windows per motion (evenly spread); None: all. For quick runs."""
    batch: int = 256
    """Windows per forecaster call and per distance batch (bounds memory)."""
    timing_repeats: int = 20
    """Batch-1 forecasts timed per forecaster and source for ``inference_ms`` (median)."""
    split: str | None = None
    """Keep only clips of this role in the forecaster's default split (``forecaster.data``:
    CHICO's official subjects, the held-out recorded clips): ``"train"``, ``"val"`` or
    ``"test"``; None keeps every clip. Learnt models are judged fairly only on clips they were
    not trained on."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.threshold) and self.threshold > 0):
            raise ConfigError(f"threshold must be a positive distance in m, got {self.threshold!r}")
        if not (np.isfinite(self.margin_rate) and self.margin_rate >= 0):
            raise ConfigError(f"margin_rate must be a finite number >= 0 m/s, got "
                              f"{self.margin_rate!r}")
        for name in ("observed", "horizon", "stride", "batch", "timing_repeats"):
            value = getattr(self, name)
            if not (isinstance(value, (int, np.integer)) and value >= 1):
                raise ConfigError(f"{name} must be a positive integer, got {value!r}")
        if self.observed < 2:
            raise ConfigError(f"observed must be >= 2 frames, got {self.observed}")
        if self.limit is not None and not (isinstance(self.limit, int) and self.limit >= 1):
            raise ConfigError(f"limit must be a positive integer or None, got {self.limit!r}")
        if self.geometry not in GEOMETRIES:
            raise ConfigError(f"unknown robot geometry {self.geometry!r}; valid: "
                              f"{choices(GEOMETRIES)}")
        if self.split is not None and self.split not in SPLITS:
            raise ConfigError(f"unknown split {self.split!r}; valid: {choices(SPLITS)} or None")

    @property
    def window(self) -> int:
        return self.observed + self.horizon

    @property
    def detector_config(self):
        """The env detector's config with this evaluation's threshold, margin and horizon
        (25 fps): its alarm rule is the one scored."""
        from hrc_env.safety.detector import DetectorConfig

        return DetectorConfig(threshold=self.threshold, margin_rate=self.margin_rate,
                              horizon=self.horizon, dt=1.0 / 25.0)

    @property
    def frame_thresholds(self) -> np.ndarray:
        """``(horizon,)`` alarm distance of each forecast frame (25 fps), m: the detector's."""
        return self.detector_config.thresholds


@dataclass(frozen=True)
class DetectionScore:
    """One row of the benchmark: a forecaster on one source (or all of them)."""

    forecaster: str
    source: str
    windows: int
    positives: int
    predicted: int
    true_positives: int
    inference_ms: float
    margin_rate: float = 0.0
    """The detector's margin growth (m/s) the row was scored with."""

    @property
    def precision(self) -> float:
        """TP / predicted positives (0 when nothing was predicted, as scikit-learn does)."""
        return self.true_positives / self.predicted if self.predicted else 0.0

    @property
    def recall(self) -> float:
        """TP / positives (0 when there are none)."""
        return self.true_positives / self.positives if self.positives else 0.0

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r > 0 else 0.0

    def to_json(self) -> dict:
        """The row in the JSON schema other tools read."""
        return {"forecaster": self.forecaster, "source": self.source, "windows": self.windows,
                "positives": self.positives, "precision": self.precision, "recall": self.recall,
                "f1": self.f1, "inference_ms": self.inference_ms,
                "margin_rate_m_per_s": self.margin_rate}


@dataclass(frozen=True)
class Windows:
    """The benchmark windows of one motion, with the robot over their future frames.

    Attributes:
        source: source name (``"procedural"``, ``"vicon"``, ``"bvh"``, ``"chico"``).
        spec: the motion's spec.
        past: ``(W, observed, 15, 3)`` m.
        future: ``(W, horizon, 15, 3)`` m, the truth.
        robot: ``(W, horizon, K, 2, 3)`` robot capsules at the future frames, m.
        radii: ``(K,)`` robot capsule radii, m.
        limb_mask: ``(W, L)`` limbs measured throughout the window.
        labels: ``(W,)`` positives (true future within the threshold).
        true_separation: ``(W,)`` minimum true future separation, m.
    """

    source: str
    spec: str
    past: np.ndarray = field(repr=False)
    future: np.ndarray = field(repr=False)
    robot: np.ndarray = field(repr=False)
    radii: np.ndarray = field(repr=False)
    limb_mask: np.ndarray = field(repr=False)
    labels: np.ndarray = field(repr=False)
    true_separation: np.ndarray = field(repr=False)

    @property
    def count(self) -> int:
        return int(self.labels.shape[0])


def window_separation(positions: np.ndarray, robot: np.ndarray, radii: np.ndarray,
                      limb_mask: np.ndarray, batch: int = 256,
                      per_frame: bool = False) -> np.ndarray:
    """Minimum limb-robot surface distance of each window over its frames ``(W,)`` (or of each
    frame, ``(W, F)``, with ``per_frame``), m.

    Args:
        positions: ``(W, F, 15, 3)`` operator joints.
        robot: ``(W, F, K, 2, 3)`` robot capsules at the same frames.
        radii: ``(K,)`` capsule radii.
        limb_mask: ``(W, L)`` limbs to include (others count as infinitely far).
        batch: windows per vectorised pass.
    """
    out = np.empty(positions.shape[:2])
    for lo in range(0, positions.shape[0], batch):
        hi = lo + batch
        d = limb_link_distances(positions[lo:hi], robot[lo:hi], radii)   # (w, F, L, K)
        d = np.where(limb_mask[lo:hi, None, :, None], d, np.inf)
        out[lo:hi] = d.min(axis=(2, 3))
    return out if per_frame else out.min(axis=1)


def source_of(spec: str) -> str:
    """The source name of a motion spec (its prefix)."""
    return spec.partition(":")[0]


class ScriptedRobot:
    """The robot's full-speed scripted cycle sampled at 25 fps, extended on demand."""

    def __init__(self, geometry: str = "chico", fps: float = 25.0) -> None:
        from hrc_env.task import RobotProgram

        self.robot = Iiwa14(geometry=geometry)
        self.program = RobotProgram(robot=Iiwa14())
        self.substeps = int(round(1.0 / fps / self.program.planner.config.control_period))
        self._q = [self.program.q]

    def capsules(self, n_frames: int) -> np.ndarray:
        """``(n_frames, K, 2, 3)`` robot capsules from the cycle's start, one per frame."""
        while len(self._q) < n_frames:
            self._q.append(self.program.advance(1.0, self.substeps).q[-1])
        return self.robot.link_capsules(np.asarray(self._q[:n_frames]))

    @property
    def radii(self) -> np.ndarray:
        return np.asarray(self.robot.capsule_radii)


def _window_starts(n_frames: int, config: CollisionEvalConfig) -> np.ndarray:
    starts = np.arange(0, n_frames - config.window + 1, config.stride)
    if config.limit is not None and starts.size > config.limit:
        starts = starts[np.linspace(0, starts.size - 1, config.limit).round().astype(int)]
    return starts


def make_windows(motion: Motion, robot: np.ndarray, radii: np.ndarray,
                 config: CollisionEvalConfig, spec: str | None = None) -> Windows:
    """Cut ``motion`` into benchmark windows against robot capsules ``(T, K, 2, 3)``.

    Raises:
        MotionError: the motion is shorter than one window or not at 25 fps.
    """
    spec = spec or motion.source
    if motion.num_frames < config.window:
        raise MotionError(f"motion {spec!r} has {motion.num_frames} frames; a benchmark window "
                          f"needs {config.window} ({config.observed} observed + "
                          f"{config.horizon} future)")
    if abs(motion.fps - 25.0) > 1e-6:
        raise MotionError(f"motion {spec!r} is at {motion.fps} fps; the benchmark needs 25")
    starts = _window_starts(motion.num_frames, config)
    frames = starts[:, None] + np.arange(config.window)[None, :]           # (W, 35)
    clip = motion.positions[frames]
    past, future = clip[:, :config.observed], clip[:, config.observed:]
    robot_future = robot[frames[:, config.observed:]]
    valid = motion.valid[frames].all(axis=1)                                # (W, 15)
    limb_mask = valid[:, LIMB_JOINTS].all(axis=-1)                          # (W, L)
    true_sep = window_separation(future, robot_future, radii, limb_mask, config.batch)
    return Windows(source=source_of(spec), spec=spec, past=past, future=future,
                   robot=robot_future, radii=np.asarray(radii), limb_mask=limb_mask,
                   labels=true_sep < config.threshold, true_separation=true_sep)


def load_windows(specs: Sequence[str], config: CollisionEvalConfig) -> list[Windows]:
    """Windows of every motion in ``specs`` (specs, files, folders or globs; see
    :func:`hrc_env.motion.expand`). From a folder, CHICO files count only if they are
    collision recordings (``*_CRASH``), as in the paper."""
    expanded: list[str] = []
    for item in specs:
        found = expand(item)
        if len(found) > 1 or found[0] != item:  # a folder or glob: CHICO collision files only
            found = [s for s in found if source_of(s) != "chico"
                     or Path(s.partition(":")[2].partition("?")[0]).stem.endswith("_CRASH")]
        expanded.extend(s for s in found if s not in expanded)
    if config.split is not None:
        from forecaster.data import split_role

        expanded = [s for s in expanded if split_role(s) == config.split]
    if not expanded:
        where = f" in the {config.split!r} split" if config.split else ""
        raise MotionError(f"no motions to evaluate{where} in {list(specs)!r}")
    scripted: ScriptedRobot | None = None
    out = []
    chain_radii = np.full(CHICO_CHAIN_POINTS - 1, CHICO_LINK_RADIUS)
    for spec in expanded:
        motion = load(spec)
        if source_of(spec) == "chico":
            if motion.robot_points is None:
                raise MotionError(f"CHICO motion {spec!r} has no recorded robot points")
            robot, radii = chain_capsules(motion.robot_points), chain_radii
        else:
            scripted = scripted or ScriptedRobot(config.geometry)
            robot, radii = scripted.capsules(motion.num_frames), scripted.radii
        out.append(make_windows(motion, robot, radii, config, spec))
    return out


def resolve_forecaster(name: str, checkpoints: dict[str, str] | None = None):
    """A ready forecaster by benchmark name (``oracle`` -> None: the truth is used).

    Learnt models load ``checkpoints[name]`` if given, else the shipped weights
    (:func:`forecaster.registry.resolve`).
    """
    from hrc_env.safety.layer import make_forecaster

    checkpoints = checkpoints or {}
    _check_name(name)
    if name == "oracle":
        return None
    if name in checkpoints:
        return forecaster.load(checkpoints[name])
    return make_forecaster(name)


def _check_name(name: str) -> None:
    try:
        registry.check(name, checkpoints=False)
    except ForecasterError as exc:
        raise ConfigError(str(exc)) from None


def _forecast(model, past: np.ndarray, horizon: int, batch: int) -> np.ndarray:
    """Batched forecasts ``(W, horizon, 15, 3)``; ForecastError on a malformed output."""
    parts = []
    for lo in range(0, past.shape[0], batch):
        chunk = read_only(past[lo:lo + batch])  # one model cannot edit the next one's input
        name = getattr(model, "name", type(model).__name__)
        parts.append(validate_forecast_batch(model.predict(chunk), chunk.shape[0], horizon, name))
    return np.concatenate(parts, axis=0)


def _latency_ms(model, past: np.ndarray, repeats: int) -> float:
    """Median wall time of one batch-1 forecast, ms."""
    if model is None:
        return 0.0
    past = read_only(past)
    model.predict(past[:1])  # warm-up (lazy sessions, caches)
    times = []
    for i in range(repeats):
        x = past[i % past.shape[0]][None]
        t0 = time.perf_counter()
        model.predict(x)
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def score_forecaster(name: str, model, windows: Sequence[Windows],
                     config: CollisionEvalConfig) -> list[DetectionScore]:
    """Rows for one forecaster: one per source and the pooled ``"all"``."""
    by_source: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    latency: dict[str, float] = {}
    rule = config.detector_config
    for w in windows:
        if model is None:
            forecast = w.future
        else:
            forecast = _forecast(model, w.past, config.horizon, config.batch)
        sep = window_separation(forecast, w.robot, w.radii, w.limb_mask, config.batch,
                                per_frame=True)
        alarm = rule.alarms(sep)
        by_source.setdefault(w.source, []).append((w.labels, alarm))
        if w.source not in latency:
            latency[w.source] = _latency_ms(model, w.past, config.timing_repeats)
    rows = []
    pooled = []
    for source, parts in by_source.items():
        truth = np.concatenate([p[0] for p in parts])
        pred = np.concatenate([p[1] for p in parts])
        pooled.append((truth, pred))
        rows.append(_score(name, source, truth, pred, latency[source], config.margin_rate))
    if len(rows) > 1:
        truth = np.concatenate([p[0] for p in pooled])
        pred = np.concatenate([p[1] for p in pooled])
        rows.append(_score(name, ALL_SOURCES, truth, pred,
                           float(np.mean([r.inference_ms for r in rows])), config.margin_rate))
    return rows


def _score(name: str, source: str, truth: np.ndarray, pred: np.ndarray,
           latency_ms: float, margin_rate: float = 0.0) -> DetectionScore:
    return DetectionScore(forecaster=name, source=source, windows=int(truth.size),
                          positives=int(truth.sum()), predicted=int(pred.sum()),
                          true_positives=int((truth & pred).sum()), inference_ms=latency_ms,
                          margin_rate=margin_rate)


def evaluate_collisions(data: Sequence[str] = DEFAULT_DATA,
                        forecasters: Sequence[str] | None = None,
                        config: CollisionEvalConfig | None = None,
                        checkpoints: dict[str, str] | None = None,
                        log=None) -> list[DetectionScore]:
    """Run the benchmark. ``forecasters`` None: all of :data:`FORECASTERS`, skipping learnt
    ones without weights (reported through ``log``); named ones must load."""
    config = config or CollisionEvalConfig()
    explicit = forecasters is not None
    names = list(forecasters) if explicit else list(FORECASTERS)
    for name in names:
        _check_name(name)
    windows = load_windows(data, config)
    scores: list[DetectionScore] = []
    for name in names:
        try:
            model = resolve_forecaster(name, checkpoints)
        except Exception as err:  # noqa: BLE001 - missing weights skip a default forecaster
            if explicit:
                raise
            if log:
                log(f"skipping {name}: {err}")
            continue
        scores.extend(score_forecaster(name, model, windows, config))
    return scores


def format_table(scores: Sequence[DetectionScore]) -> str:
    """A plain-text table like the paper's Table 4."""
    header = (f"{'forecaster':<15} {'source':<11} {'windows':>7} {'pos':>5} {'prec':>6} "
              f"{'recall':>6} {'F1':>6} {'infer ms':>9}")
    lines = [header, "-" * len(header)]
    for s in scores:
        lines.append(f"{s.forecaster:<15} {s.source:<11} {s.windows:>7d} {s.positives:>5d} "
                     f"{s.precision:>6.3f} {s.recall:>6.3f} {s.f1:>6.3f} {s.inference_ms:>9.3f}")
    return "\n".join(lines)


def write_json(scores: Sequence[DetectionScore], path: str | Path) -> Path:
    """Write ``{"results": [...]}`` with the keys of :meth:`DetectionScore.to_json`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"results": [s.to_json() for s in scores]}, indent=2) + "\n")
    return path




def detector_timings(geometry: str = "robot", repeats: int = 2000, blocks: int = 5,
                     motion: str = "procedural:polish:0") -> dict:
    """Per-call wall time of the detector on a real window (operator at the bay, scripted
    robot): ``detect`` from 25 planned configurations (forward kinematics included) and
    ``detect_capsules`` from capsules, and the distance kernel alone
    (:func:`~hrc_env.geometry.closest_capsule_pairs`) against the every-pair numpy kernel it
    replaced, per call in us: the fastest of ``blocks`` blocks of ``repeats`` calls (the least
    disturbed by other processes) and their median."""
    import timeit

    from hrc_env.safety.detector import DetectorConfig, ForecastCollisionDetector

    det = ForecastCollisionDetector(DetectorConfig(geometry=geometry))
    op = load(motion)
    scripted = ScriptedRobot(geometry)
    scripted.capsules(op.num_frames)
    q = np.asarray(scripted._q)
    horizon = det.config.horizon
    # The window whose true future comes closest to the robot: the busiest case for the checks.
    starts = np.arange(0, op.num_frames - horizon, 10)
    caps_all = det.robot.link_capsules(q)
    seps = [window_separation(op.positions[None, s:s + horizon], caps_all[None, s:s + horizon],
                              det.link_radii, np.ones((1, NUM_LIMBS), bool))[0] for s in starts]
    s = int(starts[int(np.argmin(seps))])
    forecast, plan_q = op.positions[s:s + horizon], q[s:s + horizon]
    caps = caps_all[s:s + horizon]

    def numpy_all_pairs():  # the baseline: every pair with the vectorised numpy kernel
        pairs = limb_link_distances(forecast, caps, det.link_radii).reshape(horizon, -1)
        return pairs.min(axis=1), pairs.argmin(axis=1)

    timed = {
        "detect": lambda: det.detect(forecast, plan_q),
        "detect_capsules": lambda: det.detect_capsules(forecast, caps),
        "fk": lambda: det.robot.link_capsules(plan_q),
        "kernel": lambda: closest_capsule_pairs(limb_axes(forecast), LIMB_RADII,
                                                capsule_axes(caps), det.link_radii),
        "numpy_all_pairs": numpy_all_pairs,
    }
    out = {"geometry": geometry, "links": len(det.link_names),
           "pairs": horizon * NUM_LIMBS * len(det.link_names),
           "min_separation_m": round(float(min(seps)), 4)}
    for name, fn in timed.items():
        runs = np.array(timeit.repeat(fn, number=repeats, repeat=blocks)) * 1e6 / repeats
        out[f"{name}_us"] = round(float(runs.min()), 1)          # least disturbed block
        out[f"{name}_median_us"] = round(float(np.median(runs)), 1)
    out["kernel_speedup_vs_numpy"] = round(out["numpy_all_pairs_us"] / out["kernel_us"], 2)
    return out


__all__ = ["ALL_SOURCES", "CollisionEvalConfig", "DEFAULT_DATA", "DetectionScore", "FORECASTERS",
           "ScriptedRobot", "Windows", "detector_timings", "evaluate_collisions", "format_table",
           "load_windows", "make_windows", "resolve_forecaster", "score_forecaster",
           "window_separation", "write_json"]
