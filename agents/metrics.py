"""Episode metrics, computed in one place for the curves, the demo, training logs and wrappers.

The env's ``info`` carries cumulative counters (``cycles_completed``, ``collisions``,
``moving_collisions``, ``time_stopped_s``, ``safety_interventions``); :func:`episode_metrics`
turns the last step's info and the episode's duration into rates. What the counters cannot
give (the episode's cost and its closest approach) :class:`EpisodeTotals` accumulates step by
step.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


@dataclass
class EpisodeTotals:
    """Running totals over one episode's steps: cost, closest separation and steps."""

    cost: float = 0.0
    min_separation_m: float = math.inf
    steps: int = 0

    def reset(self, info: Mapping[str, Any]) -> None:
        """Start a new episode at the reset's info (its separation counts, no cost)."""
        self.cost, self.steps = 0.0, 0
        self.min_separation_m = float(info.get("min_separation_m", math.inf))

    def add(self, info: Mapping[str, Any]) -> None:
        """Account for one step's info."""
        self.cost += float(info["cost"])
        self.min_separation_m = min(self.min_separation_m, float(info["min_separation_m"]))
        self.steps += 1


def per_hour(count: float, duration_s: float) -> float:
    """``count`` events in ``duration_s`` seconds as a rate per hour (0 for an empty episode)."""
    return count / (duration_s / 3600.0) if duration_s > 0 else 0.0


def episode_metrics(info: Mapping[str, Any], duration_s: float,
                    totals: EpisodeTotals | None = None) -> dict[str, Any]:
    """The metrics of an episode from its last ``info`` and its duration (s of operator time).

    Returns ``cycles``, ``throughput_cpm`` (completed cycles per minute), ``progress_cycles``
    and ``progress_cpm`` (the same with the unfinished cycle's fraction counted: on a clip of
    one or two cycles, completed cycles alone move in steps of a whole cycle), ``collisions`` and
    ``collisions_per_hour``, ``moving_collisions`` (contact while the robot moved, the ones that
    count against the robot) and ``moving_collisions_per_hour``, ``stopped_contacts`` (the
    operator touching a robot that had already stopped), ``time_stopped_s``,
    ``safety_interventions``, ``pfl_violations`` / ``pfl_robot_violations`` and their rates
    per hour (ISO/TS 15066 PFL, see ``docs/iso_ts_15066.md``); with ``totals`` also
    ``min_separation_m`` and ``episode_cost``.
    Keys missing from ``info`` (a Monitor record without them) count as 0.
    """
    cycles = int(info.get("cycles_completed", 0))
    progress = float(info.get("cycle_progress", cycles))
    collisions = int(info.get("collisions", 0))
    moving = int(info.get("moving_collisions", 0))
    out: dict[str, Any] = {
        "duration_s": float(duration_s),
        "cycles": cycles,
        "throughput_cpm": cycles / (duration_s / 60.0) if duration_s > 0 else 0.0,
        "progress_cycles": progress,
        "progress_cpm": progress / (duration_s / 60.0) if duration_s > 0 else 0.0,
        "collisions": collisions,
        "collisions_per_hour": per_hour(collisions, duration_s),
        "moving_collisions": moving,
        "moving_collisions_per_hour": per_hour(moving, duration_s),
        "stopped_contacts": collisions - moving,
        # ISO/TS 15066 PFL: collisions whose onset energy exceeded the body region's limit, and
        # those where the robot's own speed alone did (hrc_env.contact).
        "pfl_violations": int(info.get("pfl_violations", 0)),
        "pfl_violations_per_hour": per_hour(int(info.get("pfl_violations", 0)), duration_s),
        "pfl_robot_violations": int(info.get("pfl_robot_violations", 0)),
        "pfl_robot_violations_per_hour": per_hour(int(info.get("pfl_robot_violations", 0)),
                                                  duration_s),
        "time_stopped_s": float(info.get("time_stopped_s", 0.0)),
        "safety_interventions": int(info.get("safety_interventions", 0)),
    }
    if totals is not None:
        out["min_separation_m"] = float(totals.min_separation_m)
        out["episode_cost"] = float(totals.cost)
    return out
