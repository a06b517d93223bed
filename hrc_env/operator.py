"""The operator as the env plays them: a motion clip advanced one frame per step, with
turn-taking at the robot's bay decided while the episode runs.

Procedural operators pace their bay picks to the robot's *nominal* cycle when the clip is
generated, so a robot that runs late (slowed by a shield, or halted by a contact) is met in
the bay by a hand that was scheduled for an on-time robot. People look before they reach: with
``turn_taking="reactive"`` (the default) the playback stops at each recorded turn (the instant a
patient operator decides to reach, ``Motion.metadata["turns"]``) while the real robot's tool is
in the bay or is planned to be there before the hand arrives, and goes on a reaction time
after it has left. While waiting the operator stands still (the held frame repeats). Impatient
reaches (``ProceduralConfig.impatience``) record no turn and never wait, as before. Recorded
clips have no turns and play unchanged. ``"scripted"`` plays every clip as generated.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hrc_env.errors import ConfigError, MotionError
from hrc_env.motion import Motion

TURN_TAKING = ("reactive", "scripted")
_EPS = 1e-9  # waits are sums of frame times: 5 x 0.04 s is a 0.2 s wait

@dataclass(frozen=True)
class OperatorConfig:
    """How the env plays the operator's clip (SI units)."""

    turn_taking: str = "reactive"
    """``"reactive"``: wait at each recorded turn while the robot is in the bay (see the module
    docstring); ``"scripted"``: play the clip as generated (the benchmark before reactive
    operators)."""
    bay_radius: float = 0.08
    """The robot is "in the bay" while its tool point is within this horizontal distance (m)
    of the task's place point ..."""
    bay_height: float = 0.25
    """... and at most this high above the bench top (m; the transfer height is 0.20 m). For
    the default task at full speed this is 3.9-8.1 s into the cycle, against the 3.6-7.9 s of
    ``ProceduralConfig.robot_bay_busy`` the clips are paced to."""
    turn_margin: float = 0.4
    """The operator waits if the robot's plan has its tool in the bay at any time from the
    hand's arrival (``lead`` s ahead) to this much later, as ``take_turn`` does for the
    nominal robot (``TURN_MARGIN``)."""
    max_wait: float = 15.0
    """Longest wait at one turn (s); after it the operator reaches anyway (impatience)."""

    def __post_init__(self) -> None:
        if self.turn_taking not in TURN_TAKING:
            raise ConfigError(f"OperatorConfig.turn_taking must be one of {TURN_TAKING}, got "
                              f"{self.turn_taking!r}")
        for name in ("bay_radius", "bay_height", "turn_margin", "max_wait"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) \
                    or not np.isfinite(value) or value < 0:
                raise ConfigError(f"OperatorConfig.{name} must be a finite number >= 0, got "
                                  f"{value!r}")


def _turns(motion: Motion) -> np.ndarray:
    """``(N, 4)`` turns of ``motion``: clip frame, lead (s), reaction (s), in frame order."""
    problem = (f"motion {motion.source!r}: metadata['turns'] must be rows of finite "
               f"[time, lead, reaction] (s) with lead and reaction >= 0")
    try:
        turns = np.asarray(motion.metadata.get("turns", []), dtype=np.float64)
    except (TypeError, ValueError):
        raise MotionError(problem) from None
    turns = turns.reshape(0, 3) if turns.size == 0 else turns
    if turns.ndim != 2 or turns.shape[1] != 3 or not np.all(np.isfinite(turns)) \
            or np.any(turns[:, 1:] < 0):
        raise MotionError(problem)
    frames = np.round(turns[:, 0] * motion.fps)
    keep = (frames >= 0) & (frames < motion.num_frames)
    out = np.column_stack([frames, turns[:, 1:]])[keep]
    return out[np.argsort(out[:, 0], kind="stable")]


class OperatorPlayback:
    """One episode's operator: which clip frame plays at every env step so far.

    ``reset(motion, start)`` begins at clip frame ``start``; ``advance(robot_in_bay)`` moves to
    the next step, asking ``robot_in_bay(t0, t1)`` (is the robot's tool in the bay at some
    time from ``t0`` to ``t1`` s ahead in its plan?) only at a turn and while waiting.
    ``past``/``now``/``future`` give the played frames, ``frame`` the clip frame, ``waiting``
    whether the operator is waiting for the robot.
    """

    def __init__(self, config: OperatorConfig | None = None, frame_dt: float = 0.04):
        self.config = config or OperatorConfig()
        self.frame_dt = float(frame_dt)
        self.motion: Motion | None = None

    def reset(self, motion: Motion, start: int) -> None:
        self.motion = motion
        reactive = self.config.turn_taking == "reactive"
        self._turns = _turns(motion) if reactive else np.zeros((0, 3))
        self._next_turn = int(np.searchsorted(self._turns[:, 0], start + 1))
        self._played = np.empty(max(2 * motion.num_frames, start + 2), dtype=np.int64)
        self._played[: start + 1] = np.arange(start + 1)
        self._step = start
        # While waiting: (lead, reaction, seconds waited, seconds the robot has been seen clear).
        self._wait: tuple[float, float, float, float] | None = None
        self.waits = 0  # turns at which the operator has waited for the robot, this episode

    @property
    def frame(self) -> int:
        """The clip frame playing now."""
        return int(self._played[self._step])

    @property
    def waiting(self) -> bool:
        """Whether the operator is holding still at a turn, waiting for the robot."""
        return self._wait is not None

    @property
    def finished(self) -> bool:
        """Whether the clip's last frame is playing and the operator is not waiting."""
        return self._wait is None and self.frame + 1 >= self.motion.num_frames

    def advance(self, robot_in_bay: Callable[[float, float], bool]) -> None:
        """Play the next step's frame: the next clip frame, or the same one while waiting."""
        frame = self.frame
        if self._wait is not None and self._keep_waiting(robot_in_bay):
            self._push(frame)
            return
        frame = min(frame + 1, self.motion.num_frames - 1)
        self._push(frame)
        turns = self._turns
        if self._next_turn < len(turns) and turns[self._next_turn, 0] <= frame:
            lead, reaction = turns[self._next_turn, 1:]
            self._next_turn += 1
            if robot_in_bay(lead, lead + self.config.turn_margin):
                self._wait = (float(lead), float(reaction), 0.0, 0.0)
                self.waits += 1

    def _keep_waiting(self, robot_in_bay: Callable[[float, float], bool]) -> bool:
        """One more step of waiting? Ends a reaction time after the robot is seen clear (or
        after ``max_wait``)."""
        lead, reaction, waited, clear = self._wait
        waited += self.frame_dt
        clear = 0.0 if robot_in_bay(lead, lead + self.config.turn_margin) else clear + self.frame_dt
        if clear >= reaction - _EPS or waited >= self.config.max_wait - _EPS:
            self._wait = None
            return False
        self._wait = (lead, reaction, waited, clear)
        return True

    def _push(self, frame: int) -> None:
        self._step += 1
        if self._step >= len(self._played):
            self._played = np.concatenate([self._played, np.empty_like(self._played)])
        self._played[self._step] = frame

    # ------------------------------------------------------------------ played frames
    def past(self, history: int) -> np.ndarray:
        """``(history, 15, 3)`` played frames up to now, oldest first (a new array)."""
        return self.motion.positions[self._played[self._step - history + 1 : self._step + 1]]

    def now(self, back: int = 0) -> np.ndarray:
        """``(15, 3)`` the frame played ``back`` steps ago (0: now)."""
        return self.motion.positions[self._played[self._step - back]]

    def future(self, horizon: int) -> np.ndarray:
        """``(horizon, 15, 3)`` the clip's next frames (the oracle's "true future"), repeating
        the last frame. While waiting, the held frame: the operator keeps still as long as the
        robot stays in the bay. Turns ahead are not foreseen (they depend on the robot)."""
        if self._wait is not None:
            return np.repeat(self.now()[None], horizon, axis=0)
        idx = np.minimum(self.frame + np.arange(1, horizon + 1), self.motion.num_frames - 1)
        return self.motion.positions[idx]

    def trajectory(self) -> np.ndarray:
        """``(steps, 15, 3)`` every frame played so far, the start's history included."""
        return self.motion.positions[self._played[: self._step + 1]]


__all__ = ["OperatorConfig", "OperatorPlayback", "TURN_TAKING"]
