"""The seven action scripts, one function per CHICO action (:data:`SCRIPTS`).
"""

from __future__ import annotations

import numpy as np

from hrc_env.motion.procedural.body import Body
from hrc_env.motion.procedural.constants import (
    APPROACH_HEIGHT,
    CARRY_LIFT,
    GRASP_DWELL,
    HAMMER_BACKSWING,
    HAMMER_CONTACT,
    HAMMER_HITS,
    HAMMER_PAUSE,
    HAMMER_PEAK_SPEED,
    HEAVY_TEMPO,
    IMPACT_SCATTER,
    LIFT_ARC,
    LIFT_OVER_P,
    LIFT_RETRACT,
    POLISH_AMPLITUDE,
    POLISH_HALF_STROKE,
    POLISH_HAND_GAP,
    POLISH_INSPECT,
    POLISH_INSPECT_P,
    POLISH_STROKES,
    POLISH_TWO_HANDED_P,
    PREC_ROBOT_WAIT,
    PRECISION_DWELL,
    RELEASE_DWELL,
    SCATTER,
    TILE_HOLD_INSET,
    TILE_INSET,
    TWO_HAND_GRIP,
)
from hrc_env.motion.procedural.script import AT_REST, TURN_LEAD, Script


def _grip(body: Body, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right and left wrists holding a tile at ``centre`` by its sides, facing the operator."""
    d = centre[:2] - body.base[:2]
    right = np.array([d[1], -d[0], 0.0]) / np.linalg.norm(d)
    return centre + TWO_HAND_GRIP * right, centre - TWO_HAND_GRIP * right


def _around(body: Body, a: np.ndarray, b: np.ndarray, lift: float) -> np.ndarray:
    """A point halfway from ``a`` to ``b`` around the operator (mean angle and radius), raised."""
    da, db = a[:2] - body.base[:2], b[:2] - body.base[:2]
    ang_a, ang_b = np.arctan2(da[1], da[0]), np.arctan2(db[1], db[0])
    ang = ang_a + ((ang_b - ang_a + np.pi) % (2 * np.pi) - np.pi) / 2
    radius = (np.linalg.norm(da) + np.linalg.norm(db)) / 2
    return np.array([body.base[0] + radius * np.cos(ang), body.base[1] + radius * np.sin(ang),
                     max(a[2], b[2]) + lift])


def _script_span_light(s: Script) -> None:
    """Light P&P: one hand moves small parts from the robot's bay to the bench's far end."""
    while s.t < s.end:
        hand = s.hand()
        s.take_turn()
        s.reach_down(hand, s.pick(s.scatter(s.sites.bay, s.cfg.sites.pick_jitter)),
                     s.dwell(GRASP_DWELL))
        s.reach_down(hand, s.scatter(s.sites.light_delivery, SCATTER), s.dwell(RELEASE_DWELL))
        s.wait(s.rng.uniform(*s.cfg.wait_range))


def _script_span_heavy(s: Script) -> None:
    """Heavy P&P: two hands carry a tile from the bay to a side table, turning the trunk."""
    lift = np.array([0.0, 0.0, CARRY_LIFT])
    while s.t < s.end:
        s.take_turn(lead=2 * TURN_LEAD)
        centre = s.pick(s.scatter(s.sites.bay, s.cfg.sites.pick_jitter))
        drop = s.scatter(s.sites.heavy_delivery, SCATTER)
        via = _around(s.body, centre, drop, CARRY_LIFT)
        for k, (point, dwell) in enumerate(((centre, GRASP_DWELL), (drop, RELEASE_DWELL))):
            r, lt = _grip(s.body, point)
            s.move(right=r + lift, left=lt + lift, speed=HEAVY_TEMPO)
            s.move(right=r, left=lt, hold=s.dwell(dwell), speed=HEAVY_TEMPO)
            s.move(right=r + lift, left=lt + lift, speed=HEAVY_TEMPO)
            if k == 0:
                vr, vl = _grip(s.body, via)
                s.move(right=vr, left=vl, speed=HEAVY_TEMPO)
        s.wait(s.rng.uniform(*s.cfg.wait_range))


def _script_place_hp(s: Script) -> None:
    """Prec. P&P: the robot lays four pieces on the table's corners; the operator clears them."""
    while s.t < s.end:
        s.wait(s.rng.uniform(*PREC_ROBOT_WAIT))
        for corner in s.rng.permutation(4):
            hand = s.hand()
            s.take_turn()
            s.reach_down(hand, s.sites.corners[corner], s.dwell(PRECISION_DWELL))
            s.reach_down(hand, s.scatter(s.sites.own_bay, SCATTER), s.dwell(RELEASE_DWELL))
            s.move(**{hand: AT_REST})


def _script_place_lp(s: Script) -> None:
    """Rnd. P&P: pieces appear anywhere on the 30 x 30 cm table; the operator removes each."""
    half = s.cfg.sites.square_half
    while s.t < s.end:
        nominal = s.sites.bay + np.array([*s.rng.uniform(-half, half, 2), 0.0])
        hand = s.hand()
        s.take_turn()
        s.reach_down(hand, s.pick(nominal), s.dwell(GRASP_DWELL))
        s.reach_down(hand, s.scatter(s.sites.own_bay, SCATTER), s.dwell(RELEASE_DWELL))
        s.wait(s.rng.uniform(*s.cfg.wait_range) / 2)


def _script_lift(s: Script) -> None:
    """High Lift: parts from the robot's bay up to the 1.70 m shelf, over the robot's workspace."""
    while s.t < s.end:
        s.take_turn()
        pick = s.pick(s.scatter(s.sites.bay, s.cfg.sites.pick_jitter))
        s.reach_down("right", pick, s.dwell(GRASP_DWELL))
        shelf = s.scatter(s.sites.shelf, SCATTER)
        if s.rng.uniform() < LIFT_OVER_P:
            above = pick + np.array([0.0, 0.0, APPROACH_HEIGHT])
            s.move(right=(above + shelf) / 2 + np.array([0.0, 0.0, LIFT_ARC]))
        s.move(right=shelf, hold=s.dwell(RELEASE_DWELL))
        # Come down in front of the body: a straight line to the rest pose could pass the shoulder.
        s.move(right=(shelf + s.rest_estimate[0]) / 2 + LIFT_RETRACT * s.body.facing)
        s.wait(s.rng.uniform(*s.cfg.wait_range))


def _script_hammer(s: Script) -> None:
    """Hammer: the left hand steadies the item the robot holds; the right swings the hammer."""
    top = s.sites.impact + s.sites.raise_offset
    while s.t < s.end:
        s.move(right=top, left=s.sites.item_hold)
        for _ in range(int(s.rng.integers(HAMMER_HITS[0], HAMMER_HITS[1], endpoint=True))):
            impact = s.scatter(s.sites.impact, IMPACT_SCATTER)
            strike = 1.875 * np.linalg.norm(top - impact) / (
                s.rng.uniform(*HAMMER_PEAK_SPEED) * s.tempo)  # min-jerk peak = 1.875 D / T
            s.move(right=impact, duration=strike, hold=HAMMER_CONTACT)
            s.move(right=top, duration=strike * HAMMER_BACKSWING)
        s.move(right=AT_REST, hold=s.dwell(HAMMER_PAUSE))


def _script_polish(s: Script) -> None:
    """Polishing: strokes along the tile's border, bent over it; the left hand holds the tile."""
    cx, cy, hx, hy = s.sites.tile
    inset = TILE_INSET
    # Each edge: a point on it and the unit direction along it.
    edges = (((cx, cy - hy + inset), (1.0, 0.0)), ((cx, cy + hy - inset), (1.0, 0.0)),
             ((cx - hx + inset, cy), (0.0, 1.0)), ((cx + hx - inset, cy), (0.0, 1.0)))
    spans = (hx - inset, hx - inset, hy - inset, hy - inset)
    while s.t < s.end:
        edge = int(s.rng.integers(4))
        (px, py), (ux, uy) = edges[edge]
        amp = s.rng.uniform(*POLISH_AMPLITUDE)
        centre = s.rng.uniform(-1, 1) * max(spans[edge] - amp / 2, 0.0)
        a, b = (np.array([px + (centre + k * amp / 2) * ux, py + (centre + k * amp / 2) * uy,
                          s.sites.tile_z]) for k in (-1, 1))
        gap = POLISH_HAND_GAP * s.body.left
        if s.rng.uniform() < POLISH_TWO_HANDED_P:
            def left_of(point, gap=gap):  # both hands on the sponge
                return point + gap
        else:
            hold_x = cx - hx / 2 if edge != 2 else cx + hx / 3
            hold = np.array([hold_x, cy - hy + TILE_HOLD_INSET, s.sites.tile_z])

            def left_of(point, hold=hold):  # the left hand holds the tile still
                return hold
        lift = np.array([0.0, 0.0, APPROACH_HEIGHT / 2])
        s.move(right=a + lift, left=left_of(a) + lift)
        s.move(right=a, left=left_of(a))
        for k in range(int(s.rng.integers(*POLISH_STROKES))):
            end = b if k % 2 == 0 else a
            s.move(right=end, left=left_of(end), duration=s.dwell(POLISH_HALF_STROKE))
        if s.rng.uniform() < POLISH_INSPECT_P:
            s.move(right=AT_REST, hold=s.dwell(POLISH_INSPECT))


SCRIPTS = {
    "hammer": _script_hammer,
    "lift": _script_lift,
    "place-hp": _script_place_hp,
    "place-lp": _script_place_lp,
    "polish": _script_polish,
    "span_heavy": _script_span_heavy,
    "span_light": _script_span_light,
}
