"""Forecast collision detector: does the forecast operator come too close to the planned robot?

The paper's test (CHICO, Sec. 5.3): a collision is forecast when any operator limb comes within
13 cm of any robot link in any of the 25 forecast frames (1 s at 25 fps). Limbs are the capsules
of :mod:`hrc_env.skeleton`; the robot is the capsule model of :class:`hrc_env.robot.Iiwa14`
evaluated at the plan's future configurations, or CHICO's recorded 9-point chain as 8 cm capsules.

Forecast frame ``i`` (0-based) lies ``(i + 1) * dt`` in the future, so the robot plan must be
sampled at :attr:`DetectorConfig.times`. Distances are the exact capsule-capsule minima over
every limb x link pair and every frame, from one call of the compiled kernel
:func:`hrc_env.geometry.closest_capsule_pairs` (no Python loop over pairs or frames).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hrc_env.errors import ConfigError, ForecastError, choices
from hrc_env.geometry import (
    axis_distances,
    capsule_axes,
    closest_capsule_pairs,
    stack_batch,
    swept_separations,
)
from hrc_env.robot import CHICO_LINK_RADIUS  # the paper's 8 cm diameter robot links
from hrc_env.skeleton import LIMB_AXIS_MAP, LIMB_NAMES, LIMB_RADII, NUM_JOINTS, limb_axes
from hrc_env.workcell import DEFAULT_WORKCELL, Workcell

#: Robot geometry presets: ``"robot"`` = the iiwa's own link capsules, ``"chico"`` = the paper's
#: model (every link an 8 cm diameter capsule on the kinematic chain).
GEOMETRIES = ("robot", "chico")

#: Number of points in CHICO's recorded robot chain (base -> flange) and of links between them.
CHICO_CHAIN_POINTS = 9
CHICO_CHAIN_LINKS: tuple[str, ...] = tuple(
    f"chain_{i}_{i + 1}" for i in range(CHICO_CHAIN_POINTS - 1)
)


@dataclass(frozen=True)
class DetectorConfig:
    """Settings of :class:`ForecastCollisionDetector` (SI units)."""

    threshold: float = 0.13
    """Separation below which a forecast frame counts as a collision, m (paper: 13 cm)."""
    margin_rate: float = 0.0
    """Extra separation demanded per second of look-ahead, m/s: frame ``k`` alarms below
    ``threshold + margin_rate * (k + 1) * dt``. A forecast's error grows with its horizon, so
    a growing margin buys recall for far frames without stopping for near ones (0: the paper's
    fixed threshold)."""
    horizon: int = 25
    """Number of forecast frames checked (paper: 25 = 1 s)."""
    dt: float = 0.04
    """Time between forecast frames, s (CHICO's 25 fps)."""
    geometry: str = "robot"
    """Robot capsule preset when the detector builds its own robot; one of :data:`GEOMETRIES`."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.threshold) and self.threshold > 0):
            raise ConfigError(f"DetectorConfig.threshold must be a positive distance in m, got "
                              f"{self.threshold!r}")
        if not (np.isfinite(self.margin_rate) and self.margin_rate >= 0):
            raise ConfigError(f"DetectorConfig.margin_rate must be a finite number >= 0 m/s, "
                              f"got {self.margin_rate!r}")
        if not (isinstance(self.horizon, (int, np.integer)) and self.horizon >= 1):
            raise ConfigError(f"DetectorConfig.horizon must be a positive integer, got "
                              f"{self.horizon!r}")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ConfigError(f"DetectorConfig.dt must be a positive time in s, got {self.dt!r}")
        if self.geometry not in GEOMETRIES:
            raise ConfigError(f"unknown detector geometry {self.geometry!r}; valid: "
                              f"{choices(GEOMETRIES)}")

    @property
    def times(self) -> np.ndarray:
        """``(horizon,)`` future times of the forecast frames, s: where to sample the robot plan."""
        return np.arange(1, self.horizon + 1) * self.dt

    @property
    def thresholds(self) -> np.ndarray:
        """``(horizon,)`` alarm distance of each forecast frame, m."""
        return self.threshold + self.margin_rate * self.times

    def alarms(self, per_frame: np.ndarray) -> np.ndarray:
        """The alarm rule, once for the env and the evaluation: ``(..., horizon)`` forecast
        separations (m) -> ``(...)`` bool, True where any frame is below its threshold."""
        return (np.asarray(per_frame) < self.thresholds).any(axis=-1)


@dataclass(frozen=True)
class Detection:
    """Result of one forecast check.

    Attributes:
        alarm: True when some forecast frame's separation is below its threshold
            (:attr:`DetectorConfig.thresholds`).
        time_to_collision: ``(k + 1) * dt`` for the first such frame ``k``, s; ``inf`` if none.
        limb: name of the operator limb of the closest pair in the decisive frame (the first
            alarm frame, or the frame of minimum separation when there is no alarm).
        link: name of the robot link of that pair.
        min_separation: minimum forecast surface separation over all frames, m (< 0 = overlap).
        per_frame: ``(horizon,)`` minimum separation of each forecast frame, m (read-only).
        frame: index of the decisive frame.
    """

    alarm: bool
    time_to_collision: float
    limb: str
    link: str
    min_separation: float
    per_frame: np.ndarray = field(repr=False)
    frame: int


def chain_capsules(points: np.ndarray) -> np.ndarray:
    """Segments ``(..., P-1, 2, 3)`` joining consecutive points of a chain ``(..., P, 3)``.

    CHICO records its robot as 9 points base -> flange; the paper's test uses each consecutive
    pair as a link of radius :data:`CHICO_LINK_RADIUS`.
    """
    points = np.asarray(points, dtype=np.float64)
    return np.stack((points[..., :-1, :], points[..., 1:, :]), axis=-2)


def limb_link_distances(positions: np.ndarray, capsules: np.ndarray,
                        radii: np.ndarray) -> np.ndarray:
    """Exact surface distances between every operator limb and every robot capsule.

    Args:
        positions: ``(..., 15, 3)`` operator joints, m.
        capsules: ``(..., K, 2, 3)`` robot capsule axis end points, m (same leading shape).
        radii: ``(K,)`` robot capsule radii, m.

    Returns:
        ``(..., L, K)`` distances, m, negative where capsules overlap; equal to
        ``geometry.capsule_distances(limb_segments(positions), LIMB_RADII, capsules, radii)``
        and to :func:`hrc_env.geometry.segment_distance` minus the radii within 1e-7 m (the
        squared distance is expanded in dot products, so axes that touch come out at
        sqrt(rounding) ~ 2e-8 m instead of 0).

    :func:`hrc_env.geometry.axis_distances` with the limb segments taken from one linear map of
    the joints (no ``limb_segments`` call on the hot path).
    """
    dist = axis_distances(limb_axes(positions), capsule_axes(capsules))
    dist -= LIMB_RADII[:, None] + np.asarray(radii, dtype=np.float64)
    return dist


def frame_separations(positions: np.ndarray, capsules: np.ndarray,
                      radii: np.ndarray) -> np.ndarray:
    """``(...)`` minimum limb-link surface distance per frame (leading shape of the inputs), m."""
    d = limb_link_distances(positions, capsules, radii)
    return d.reshape(*d.shape[:-2], -1).min(axis=-1)


def validate_forecast(forecast: np.ndarray, horizon: int, joints: int = NUM_JOINTS) -> np.ndarray:
    """The forecast as float64 ``(horizon, joints, 3)`` (15 joints; a multiple of 15 for the
    bodies of several forecasts side by side); :class:`ForecastError` if shape or values are
    wrong."""
    arr = np.asarray(forecast, dtype=np.float64)
    if arr.shape != (horizon, joints, 3):
        raise ForecastError(f"forecast must have shape ({horizon}, {joints}, 3) "
                            f"(frames, joints, xyz in m), got {arr.shape}")
    if not np.isfinite(arr).all():
        frame, joint = np.argwhere(~np.isfinite(arr))[0][:2]
        raise ForecastError(f"forecast has a non-finite value at frame {frame}, joint {joint}")
    return arr


def validate_forecast_batch(out, batch: int, horizon: int, model: str) -> np.ndarray:
    """A forecaster's raw output for ``batch`` histories as float64 ``(batch, horizon, 15, 3)``;
    :class:`ForecastError` naming ``model`` if the shape or the values are wrong."""
    arr = np.asarray(out, dtype=np.float64)
    if arr.shape != (batch, horizon, NUM_JOINTS, 3):
        raise ForecastError(f"forecaster {model} returned shape {arr.shape} for {batch} "
                            f"histories; expected ({batch}, {horizon}, {NUM_JOINTS}, 3)")
    if not np.isfinite(arr).all():
        raise ForecastError(f"forecaster {model} returned non-finite values")
    return arr


class ForecastCollisionDetector:
    """Checks a forecast operator against the robot's planned motion over the same horizon.

    Args:
        config: thresholds, horizon and robot geometry preset.
        robot: an object with ``link_capsules(q (..., 7)) -> (..., K, 2, 3)``, ``capsule_radii``
            ``(K,)`` and ``capsule_names``; default: ``hrc_env.robot.Iiwa14`` mounted per
            ``workcell`` with ``config.geometry`` capsules.
        workcell: where the default robot stands.
    """

    def __init__(self, config: DetectorConfig | None = None, robot=None,
                 workcell: Workcell = DEFAULT_WORKCELL) -> None:
        self.config = config or DetectorConfig()
        self._thresholds = self.config.thresholds
        if robot is None:
            from hrc_env.robot import Iiwa14

            robot = Iiwa14(workcell.robot_base_transform(), geometry=self.config.geometry)
        self.robot = robot
        self.link_radii = np.asarray(robot.capsule_radii, dtype=np.float64)
        self.link_names = tuple(robot.capsule_names)
        self._links = np.arange(len(self.link_names))
        self._limb_radii = np.broadcast_to(LIMB_RADII, (1, 2, self.config.horizon,
                                                        len(LIMB_RADII))).copy()

    def detect(self, forecast: np.ndarray, plan_q: np.ndarray) -> Detection:
        """Check ``forecast`` ``(H, 15, 3)`` against the plan ``plan_q`` ``(H, 7)`` (rad), both
        at :attr:`DetectorConfig.times`."""
        return self.detect_many([forecast], [plan_q])[0]

    def detect_many(self, forecasts, plans_q) -> list[Detection]:
        """:meth:`detect` of several operators, each against its own plan (one forecast
        ``(H, 15, 3)`` and one plan ``(H, 7)`` per env of a vector env), with one kinematics
        and one distance call for all; each result equals its own :meth:`detect`."""
        horizon = self.config.horizon
        qs = []
        for plan_q in plans_q:
            q = np.asarray(plan_q, dtype=np.float64)
            if q.shape != (horizon, 7) or not np.isfinite(q).all():
                raise ConfigError(f"plan_q must be a finite ({horizon}, 7) array of joint angles "
                                  f"in rad (the plan at DetectorConfig.times), got shape "
                                  f"{q.shape}")
            qs.append(q)
        fcs = [validate_forecast(fc, horizon) for fc in forecasts]
        capsules = self.robot.link_capsules(np.concatenate(qs) if len(qs) > 1 else qs[0])
        n = len(fcs)
        owner = np.arange(n)
        per_frame, best = swept_separations(stack_batch(fcs), LIMB_AXIS_MAP, owner,
                                            self._limb_radii, np.zeros(n, dtype=np.intp),
                                            np.full(n, horizon), capsules, self._links,
                                            self.link_radii)
        return [self._detection(per_frame[i], best[i], self.link_names) for i in range(n)]

    def detect_batch(self, forecast: np.ndarray, plans_q: np.ndarray) -> tuple[np.ndarray,
                                                                                np.ndarray]:
        """Check one forecast ``(H, 15, 3)`` against N candidate plans ``(N, H, 7)`` at once
        (one kinematics and one distance call): ``(N, H)`` per-frame separations (m) and
        ``(N,)`` alarms."""
        horizon = self.config.horizon
        q = np.asarray(plans_q, dtype=np.float64)
        if q.ndim != 3 or q.shape[1:] != (horizon, 7) or not np.isfinite(q).all():
            raise ConfigError(f"plans_q must be a finite (N, {horizon}, 7) array of joint angles "
                              f"in rad, got shape {q.shape}")
        fc = validate_forecast(forecast, horizon)
        n = q.shape[0]
        caps = self.robot.link_capsules(q.reshape(n * horizon, 7))
        zeros = np.zeros(n, dtype=np.intp)
        per_frame, _ = swept_separations(fc[None], LIMB_AXIS_MAP, zeros, self._limb_radii, zeros,
                                         np.full(n, horizon), caps, self._links,
                                         self.link_radii)
        return per_frame, self.config.alarms(per_frame)

    def detect_chain(self, forecast: np.ndarray, robot_points: np.ndarray) -> Detection:
        """Check against CHICO's recorded robot chain ``(H, 9, 3)`` m as 8 cm capsules."""
        pts = np.asarray(robot_points, dtype=np.float64)
        if pts.shape != (self.config.horizon, CHICO_CHAIN_POINTS, 3):
            raise ConfigError(f"robot_points must have shape ({self.config.horizon}, "
                              f"{CHICO_CHAIN_POINTS}, 3), got {pts.shape}")
        radii = np.full(CHICO_CHAIN_POINTS - 1, CHICO_LINK_RADIUS)
        return self.detect_capsules(forecast, chain_capsules(pts), radii, CHICO_CHAIN_LINKS)

    def detect_capsules(self, forecast: np.ndarray, capsules: np.ndarray,
                        radii: np.ndarray | None = None,
                        names: tuple[str, ...] | None = None) -> Detection:
        """Check ``forecast`` ``(H, 15, 3)`` against robot capsules ``(H, K, 2, 3)`` m with
        ``radii`` ``(K,)`` and link ``names`` (default: this detector's robot's)."""
        cfg = self.config
        fc = validate_forecast(forecast, cfg.horizon)
        caps = np.asarray(capsules, dtype=np.float64)
        radii = self.link_radii if radii is None else np.asarray(radii, dtype=np.float64)
        names = self.link_names if names is None else tuple(names)
        nk = len(names)
        if caps.shape != (cfg.horizon, nk, 2, 3) or radii.shape != (nk,):
            raise ConfigError(f"robot capsules must have shape ({cfg.horizon}, {nk}, 2, 3) with "
                              f"{nk} radii, got {caps.shape} and {radii.shape}")
        # Exact per-frame minima; only pairs that can be a frame's closest get the exact kernel.
        per_frame, best = closest_capsule_pairs(limb_axes(fc), LIMB_RADII, capsule_axes(caps),
                                                radii)
        return self._detection(per_frame, best, names)

    def _detection(self, per_frame: np.ndarray, best: np.ndarray,
                   names: tuple[str, ...]) -> Detection:
        """The :class:`Detection` of per-frame minimum separations ``(H,)`` and their flat
        limb x link pair indices."""
        cfg = self.config
        nk = len(names)
        below = np.flatnonzero(per_frame < self._thresholds)
        alarm = below.size > 0
        frame = int(below[0]) if alarm else int(per_frame.argmin())
        limb, link = divmod(int(best[frame]), nk)
        per_frame = per_frame.copy()
        per_frame.setflags(write=False)
        return Detection(
            alarm=bool(alarm),
            time_to_collision=(frame + 1) * cfg.dt if alarm else float("inf"),
            limb=LIMB_NAMES[limb],
            link=names[link],
            min_separation=float(per_frame.min()),
            per_frame=per_frame,
            frame=frame,
        )
