"""What the robot sees of the operator: the played frames through a model of the sensor.

The recorded clips are clean motion capture, replayed without delay. A camera or depth-sensor
skeleton in a real cell is late, noisy, loses frames and puts the joints where its own model
puts them, and hides joints behind the body or the robot. :class:`SensorConfig` models those
five effects, so a shield tuned on clean data can be checked against a sensor the project does
not have:

- ``latency_s``: the newest frame the robot has is the one taken ``ceil(latency_s /
  frame_dt)`` frames ago (frames arrive whole, so a 60 ms latency at 40 ms frames is two
  frames);
- ``noise_m``: independent Gaussian noise on every joint of every frame (std per axis);
- ``dropout``: the probability that a frame is lost; the sensor then repeats the last frame it
  delivered (the forecaster sees the operator stall);
- ``offset_m``: one constant offset per joint, drawn per episode (std per axis): the sensor's
  own joint placement;
- ``occlusion``: the fraction of the time each joint is hidden, in spells of ``occlusion_s``
  on average (a two-state Markov chain per joint and frame); a hidden joint keeps its last
  delivered position.

Only what the robot decides on goes through the sensor: the observed history, the forecast
made from it, and every safety layer's input. The sensor also says which frames and joints it
lost (:meth:`Sensor.delivered`, as a driver's timestamps and joint confidences would), so the
forecast shield can put them back (:func:`restore_lost`, :func:`read_ahead`;
``ShieldConfig.lost_frames``). Contacts, separations, costs and the oracle's true future use
the real body. With the defaults the sensor is exact and draws nothing, so
episodes are those of an env without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numba
import numpy as np

from hrc_env.config import check_fields
from hrc_env.errors import ConfigError
from hrc_env.skeleton import NUM_JOINTS


@dataclass(frozen=True)
class SensorConfig:
    """The operator sensor (SI units); the defaults are an exact, instant sensor."""

    latency_s: float = 0.0
    """Age of the newest frame the robot has (s), rounded up to whole frames."""
    noise_m: float = 0.0
    """Std per axis of the independent noise on each joint of each frame (m)."""
    dropout: float = 0.0
    """Probability that a frame is lost (the previous delivered frame repeats), in [0, 1)."""
    offset_m: float = 0.0
    """Std per axis of one constant offset per joint, drawn per episode (m)."""
    occlusion: float = 0.0
    """Fraction of the time each joint is hidden (its last delivered position repeats), in
    [0, 1)."""
    occlusion_s: float = 0.2
    """Mean length of a hidden spell (s), > 0; spells begin and end at random, per joint."""

    def __post_init__(self) -> None:
        check_fields(self)  # finite real numbers
        for f in fields(self):
            if getattr(self, f.name) < 0:
                raise ConfigError(f"SensorConfig.{f.name} must be >= 0, got "
                                  f"{getattr(self, f.name)!r}")
        for name in ("dropout", "occlusion"):
            if getattr(self, name) >= 1:
                raise ConfigError(f"SensorConfig.{name} must be below 1 (a sensor that delivers "
                                  f"something), got {getattr(self, name)!r}")
        if self.occlusion_s <= 0:
            raise ConfigError(f"SensorConfig.occlusion_s must be > 0 s, got {self.occlusion_s!r}")

    @property
    def exact(self) -> bool:
        """True for the defaults: the robot sees the played frames themselves."""
        return not (self.latency_s or self.noise_m or self.dropout or self.offset_m
                    or self.occlusion)

    def occlusion_rates(self, frame_dt: float) -> tuple[float, float]:
        """Per-frame probabilities that a visible joint becomes hidden and a hidden one visible:
        spells of ``occlusion_s`` on average, hidden ``occlusion`` of the time."""
        spell = max(self.occlusion_s / frame_dt, 1.0)
        hide = self.occlusion / ((1.0 - self.occlusion) * spell)
        if hide > 1.0:
            raise ConfigError(f"SensorConfig.occlusion {self.occlusion} cannot be reached with "
                              f"spells of {self.occlusion_s} s at {frame_dt} s frames; lower it "
                              f"or lengthen occlusion_s")
        return hide, 1.0 / spell

    def lag_frames(self, frame_dt: float) -> int:
        """Frames between the newest delivered frame and now."""
        return lag_frames(self.latency_s, frame_dt)


def lag_frames(latency_s: float, frame_dt: float) -> int:
    """A latency in whole frames, rounded up (frames arrive whole); also the shield's
    ``ShieldConfig.latency_s``."""
    return int(math.ceil(latency_s / frame_dt - 1e-9))


class Sensor:
    """The frames the sensor has delivered, in a ring of the last ``history + lag`` ones.

    ``reset`` takes the episode's starting history, ``record`` each new played frame, and
    ``past`` returns what the robot has at this step: ``history`` frames ending ``lag`` frames
    ago (before the first recorded frame, the first one repeats)."""

    def __init__(self, config: SensorConfig, frame_dt: float, history: int) -> None:
        self.config = config
        self.exact = config.exact  # read every step: the frozen config's answer, once
        self.lag = config.lag_frames(frame_dt)
        self.history = history
        self._ring = np.zeros((history + self.lag, NUM_JOINTS, 3))
        # False: a lost frame or hidden joint, whose last delivered position repeats
        self._fresh = np.ones((history + self.lag, NUM_JOINTS), dtype=bool)
        self._rates = config.occlusion_rates(frame_dt) if config.occlusion else None
        self._hidden = np.zeros(NUM_JOINTS, dtype=bool)
        self._count = 0
        self._offset = np.zeros((NUM_JOINTS, 3))
        self._rng: np.random.Generator | None = None

    def reset(self, frames: np.ndarray, rng: np.random.Generator) -> None:
        """Start an episode from its ``(T, 15, 3)`` starting frames, drawing from ``rng``."""
        cfg = self.config
        self._rng = rng
        self._count = 0
        self._offset = rng.normal(scale=cfg.offset_m, size=(NUM_JOINTS, 3)) if cfg.offset_m \
            else 0.0
        if cfg.occlusion:  # the chains start in their stationary state
            self._hidden = rng.random(NUM_JOINTS) < cfg.occlusion
        for frame in frames:
            self.record(frame)

    def record(self, frame: np.ndarray) -> None:
        """Take the ``(15, 3)`` frame just played."""
        cfg, n, i = self.config, len(self._ring), self._count % len(self._ring)
        lost = cfg.dropout and self._rng.random() < cfg.dropout  # drawn every frame: repeatable
        if self._rates is not None:  # every frame too, lost or not: time passes
            hide, show = self._rates
            u = self._rng.random(NUM_JOINTS)
            self._hidden = np.where(self._hidden, u >= show, u < hide)
        first = self._count == 0  # nothing delivered before it to repeat
        if lost and not first:
            self._ring[i] = self._ring[(self._count - 1) % n]
            self._fresh[i] = False
        else:
            seen = frame + self._offset
            if cfg.noise_m:
                seen = seen + self._rng.normal(scale=cfg.noise_m, size=frame.shape)
            if self._rates is not None and not first:
                seen = np.where(self._hidden[:, None], self._ring[(self._count - 1) % n], seen)
                self._fresh[i] = ~self._hidden
            else:
                self._fresh[i] = True
            self._ring[i] = seen
        self._count += 1

    def past(self, history: int) -> np.ndarray:
        """``(history, 15, 3)`` the delivered frames the robot has now, oldest first."""
        return self._ring[self._indices(history)]

    def delivered(self, history: int) -> np.ndarray:
        """``(history, 15)`` bool for the joints of :meth:`past`: False where the frame was lost
        or the joint hidden, and its last delivered position repeats (what a driver knows from
        its timestamps and joint confidences)."""
        return self._fresh[self._indices(history)]

    def _indices(self, history: int) -> np.ndarray:
        if history > self.history:
            raise ValueError(f"the sensor keeps {self.history} frames, asked for {history}")
        end = self._count - self.lag
        return np.maximum(np.arange(end - history, end), 0) % len(self._ring)


#: The joint a hidden joint is carried along with (its parent towards the pelvis; -1: none).
CARRIER = (-1, 0, 1, 2, 0, 4, 5, 8, 0, 8, 9, 10, 8, 12, 13)
CARRY_ORDER = (1, 2, 3, 4, 5, 6, 8, 7, 9, 10, 11, 12, 13, 14)  # parents first; not the pelvis


def restore_lost(past: np.ndarray, delivered: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Histories with their lost frames and hidden joints put back, and how stale each one is,
    vectorised over ``(B, T, 15, 3)`` histories and their delivered flags, ``(B, T, 15)`` per
    joint or ``(B, T)`` per frame (the first frame counts as delivered). A lost frame or a
    hidden joint repeats its last delivered position, which a forecaster reads as the operator
    (or the joint) stalling and then jumping:

    - a lost stretch of a joint between two delivered positions becomes their linear
      interpolation;
    - a joint still hidden at the end moves on with its parent joint (:data:`CARRIER`) from
      where it was last seen; a still parent leaves it there;
    - the ``k`` frames at the end in which no joint was delivered make the newest delivered
      frame ``k`` frames old: the history is shifted to end there (its oldest frames repeat
      its first), and ``k`` is returned, so the forecast is read ``k`` frames further ahead
      (:func:`read_ahead`), as for a known latency.

    Returns ``(histories (B, T, 15, 3) float64, k (B,) int)``; a history with everything
    delivered comes back unchanged with ``k`` 0. One compiled loop (it runs on the hot path of
    every step with something lost); ``tests/test_sensor.py`` states the same rule in numpy
    and holds it to that, bit for bit."""
    past = np.ascontiguousarray(past, dtype=np.float64)
    n, t, v = past.shape[:3]
    fresh = np.asarray(delivered, dtype=bool)
    if fresh.shape == (n, t):
        fresh = np.repeat(fresh[:, :, None], v, axis=2)
    if fresh.shape != (n, t, v) or past.shape[3:] != (3,):
        raise ValueError(f"delivered flags of shape {np.shape(delivered)} for histories of "
                         f"shape {past.shape}")
    carry = v == len(CARRIER)
    return _restore_kernel(past, np.ascontiguousarray(fresh), carry)


@numba.njit(cache=True, nogil=True)
def _restore_kernel(past, fresh, carry):  # pragma: no cover  (compiled)
    n, t, v = fresh.shape
    out = np.empty_like(past)
    stale = np.zeros(n, dtype=np.int64)
    filled = np.empty((t, v, 3))
    before = np.empty((t, v), dtype=np.int64)
    still = np.zeros((t, v), dtype=np.bool_)
    for b in range(n):
        newest = 0
        for j in range(v):
            last = 0
            for i in range(t):
                if i == 0 or fresh[b, i, j]:
                    last = i
                before[i, j] = last
            if last > newest:
                newest = last
            nxt = -1  # the next delivered frame after i (-1: none)
            for i in range(t - 1, -1, -1):
                if i == 0 or fresh[b, i, j]:
                    nxt = i
                lo = before[i, j]
                still[i, j] = nxt < 0 and lo < i
                if nxt >= 0 and nxt > lo:
                    w = (i - lo) / (nxt - lo)
                else:
                    w = 0.0
                hi = nxt if nxt >= 0 else t - 1
                for c in range(3):
                    a = past[b, lo, j, c]
                    filled[i, j, c] = a + w * (past[b, hi, j, c] - a)
        k = t - 1 - newest
        stale[b] = k
        for p in range(t):
            src = p - k if p >= k else 0
            for j in range(v):
                for c in range(3):
                    out[b, p, j, c] = filled[src, j, c]
        if carry:
            for j in CARRY_ORDER:
                parent = CARRIER[j]
                for p in range(t):
                    src = p - k if p >= k else 0
                    if still[src, j]:
                        f = before[src, j] + k
                        for c in range(3):
                            out[b, p, j, c] = out[b, p, j, c] + (out[b, p, parent, c]
                                                                   - out[b, f, parent, c])
    return out, stale


def ahead(horizon: int, lag: int) -> np.ndarray:
    """Look-ahead frame indices ``k + lag``, held at the horizon's last frame."""
    return np.minimum(np.arange(horizon) + lag, horizon - 1)


def read_ahead(forecast: np.ndarray, stale: np.ndarray) -> np.ndarray:
    """``(B, H, ...)`` forecasts each read ``stale[b]`` frames further ahead (frame ``j`` is the
    forecast's ``j + k``, the last frames holding the horizon's end): frame ``j`` of the result
    is then the operator ``j`` frames after now, for a history whose newest frame is ``k``
    frames old."""
    forecast = np.asarray(forecast)
    h = forecast.shape[1]
    ix = np.minimum(np.arange(h)[None, :] + np.asarray(stale)[:, None], h - 1)
    return forecast[np.arange(len(forecast))[:, None], ix]
