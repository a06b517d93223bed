"""Online recalibration of the shield's clearance margins (adaptive conformal quantile tracking).

The calibrated margins (:mod:`forecaster.clearance`) hold on data like the calibration set. On
a person, sensor or motion the calibration never saw they may be too small (the forecaster errs
more) or too large. This module corrects them while the cell runs, from the forecasts the
shield has already been given and the poses that have since come true.

Each step, for every look-ahead ``k`` whose forecast made ``k`` steps ago is due now, the
*clearance score* is that forecast body's distance to the robot where it is now minus the true
body's (m; positive: the operator came closer than forecast), as in the calibration. Frames
forecast within ``near_m`` of the robot score, as there. Per level (``alpha`` and
``parked_alpha``) and look-ahead frame, the margin's offset ``q`` then follows the quantile
tracker of conformal PID control (Angelopoulos, Candes and Tibshirani, 2023):

    ``q <- q + rate x (miss - level)``, ``miss = score > calibrated margin + q``

(``q`` as it is now, when the score arrives: compared with the ``q`` of ``k`` steps ago, a run of
misses would go on raising frame ``k``'s margin for ``k`` steps after it already covered them).
``q`` stays in ``[0, max_extra]``: the margins grow after a run of misses, until the share of
misses is back at the level, and shrink back towards the calibration while they are covered,
never below it. So where the forecaster errs more than on its calibration data (a new person,
sensor or motion) the margins widen, and where it errs less they stay as calibrated. All
look-ahead frames are updated at once (one distance call for the due frames and the truth).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hrc_env.geometry import min_capsule_distance
from hrc_env.skeleton import LIMB_RADII, limb_segments


@dataclass(frozen=True)
class OnlineState:
    """What the tracker has seen since its reset (for ``info`` and evaluation)."""

    offsets_m: np.ndarray
    """``(2, H)`` current offsets of the moving (alpha) and parked margins, m."""
    scored: np.ndarray
    """``(H,)`` scored frames per look-ahead."""
    misses: np.ndarray
    """``(2, H)`` scored frames whose score exceeded the margin in use, per level."""


class OnlineMargins:
    """Clearance margins ``(moving, parked)`` corrected online from the forecasts' outcomes.

    Args:
        moving, parked: ``(H, 17)`` calibrated clearance margins at ``levels`` (m).
        levels: ``(alpha, parked_alpha)``, the miscoverage each margin aims at.
        robot: the kinematic model (``link_capsules``, ``capsule_radii``), for the distances.
        rate: step of the offsets per scored frame, m (> 0).
        max_extra: the most an offset may add to a calibrated margin, m.
        near_m: forecast distance under which a frame scores (the calibration's).
    """

    def __init__(self, moving: np.ndarray, parked: np.ndarray, levels: tuple[float, float],
                 robot, rate: float, max_extra: float, near_m: float) -> None:
        self.base = np.stack([np.asarray(moving, float), np.asarray(parked, float)])  # (2, H, L)
        self.horizon = self.base.shape[1]
        self.levels = np.asarray(levels, dtype=float)[:, None]
        self.robot = robot
        self.rate, self.near_m = float(rate), float(near_m)
        # Offsets act on the frame's margin (the same for every limb in clearance margins). They
        # only add to the calibration: a two-sided tracker, which also shrinks over-covered
        # margins, let more moving collisions through on validation operators
        # (docs/results/online.md).
        self._frame_base = self.base.max(axis=2)
        self._low = np.zeros_like(self._frame_base)
        self._high = np.full_like(self._frame_base, float(max_extra))
        self._robot_radii = np.asarray(robot.capsule_radii, dtype=float)
        self.reset()

    def reset(self) -> None:
        """Back to the calibrated margins, with no forecast pending."""
        h = self.horizon
        self.offsets = np.zeros((2, h))
        self._forecasts = np.zeros((h, h, 15, 3))  # slot s: the forecast made at step s mod H
        self._filled = np.zeros(h, dtype=bool)
        self._step = 0
        self.scored = np.zeros(h, dtype=np.int64)
        self.misses = np.zeros((2, h), dtype=np.int64)

    def margins(self) -> np.ndarray:
        """``(2, H, 17)`` this step's (moving, parked) limb margins, m."""
        return np.maximum(self.base + self.offsets[:, :, None], 0.0)

    def observe(self, operator_now: np.ndarray, robot_q: np.ndarray,
                forecast: np.ndarray | None) -> None:
        """Score the forecasts due now against ``operator_now`` ``(15, 3)`` with the robot at
        ``robot_q`` ``(7,)``, update the offsets, then keep this step's ``forecast``
        ``(H, 15, 3)`` (None: no forecast this step) for the steps it reaches."""
        h = self.horizon
        k = np.arange(1, h + 1)  # look-ahead of each due frame
        slots = (self._step - k) % h
        due = self._filled[slots] & (k <= self._step)
        if due.any():
            caps = self.robot.link_capsules(np.asarray(robot_q, dtype=float))
            frames = self._forecasts[slots[due], k[due] - 1]  # (D, 15, 3)
            bodies = limb_segments(np.concatenate([frames, np.asarray(operator_now)[None]]))
            dist = min_capsule_distance(bodies, LIMB_RADII, caps[None],
                                        self._robot_radii).distance
            score, d_forecast = dist[:-1] - dist[-1], dist[:-1]
            near = d_forecast < self.near_m
            if near.any():
                f = k[due][near] - 1
                miss = score[near][None] > self._frame_base[:, f] + self.offsets[:, f]
                self.offsets[:, f] = np.clip(
                    self.offsets[:, f] + self.rate * (miss - self.levels),
                    self._low[:, f], self._high[:, f])
                self.scored[f] += 1
                self.misses[:, f] += miss
        slot = self._step % h
        if forecast is None:
            self._filled[slot] = False
        else:
            self._forecasts[slot] = forecast
            self._filled[slot] = True
        self._step += 1

    def state(self) -> OnlineState:
        return OnlineState(self.offsets.copy(), self.scored.copy(), self.misses.copy())
