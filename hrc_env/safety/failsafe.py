"""The minimal-intervention shield: a failsafe trajectory verified against the forecast each step.

Every step (one 40 ms operator frame) the shield lets the requested motion run for one more step
only if, from the state it leads to, a jerk-limited fallback (brake to a stop) keeps the robot's
capsules clear of the forecast operator over the whole horizon, with each limb inflated by its
calibrated forecast margin for that look-ahead (:mod:`forecaster.calibration`) plus a fixed
clearance. This is the structure of verified safety shields for manipulators (a failsafe
trajectory checked every control cycle), with the forecast in place of worst-case reachable sets.

Candidates, tried in up to three batched checks (one forward-kinematics call and one distance
call each, never a Python loop over candidates for the geometry):

1. the request: ``speed`` for one step, then brake;
2. if that is not clear: the request slowed to each of ``ShieldConfig.speed_fractions`` (then
   brake), and braking now;
3. if none of those will do: backing off along the robot's own executed path to configurations
   ``ShieldConfig.retreat_distances`` back (jerk-limited, then wait there). Every candidate's
   verdict is its own, so this decides as one check of all candidates would, and most
   interventions never plan a back-off.

"Clear" is judged on the frames in which a candidate still moves, with the margins at
``alpha`` (the hard test: no contact with a moving robot). The frames after it has come to rest
use the looser margins at ``parked_alpha``: ISO/TS 15066 permits contact with a stopped robot,
so they only decide whether to back off. The executed command is the fastest clear slowed
candidate ("slow"); else braking ("stop") when it is clear and its resting robot is too; else
the nearest back-off clear in both ("retreat"); else braking if it is clear while moving; else
(nothing clear) the candidate of largest clearance among braking and backing off. The shield
resumes as soon as a check passes,
and it can only slow or back the robot off relative to the request, never speed it up.

With ``ShieldConfig(contact="pfl")`` the clearance judgement follows ISO/TS 15066's power and
force limiting instead of forbidding every contact: a frame whose inflated limbs touch the
candidate's robot still counts as clear when every touching pair would transfer at most
``pfl_fraction`` of its body region's permissible energy (:func:`pfl_contact_clear`). This
applies to every frame (moving, settling and parked: a resting robot brings no energy of its
own, so there only the forecast limb's speed can exceed a limit). Only that judgement changes:
the margins, the candidates and the choice among them are those of the contact-free shield, so
PFL can only let more candidates pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from hrc_env.contact import (
    REGION_MASS,
    REGION_QUASI_STATIC,
    REGION_TRANSIENT,
    ContactConfig,
    bench_box,
    limb_region,
    transferred_energy,
)
from hrc_env.geometry import (
    capsule_distances,
    segment_closest_points,
    stack_batch,
    swept_separations,
)
from hrc_env.safety.shield import SafetyCommand
from hrc_env.skeleton import LIMB_NAMES, LIMB_RADII, bodies_axis_map, limb_segments
from hrc_env.task import PathMemory
from hrc_env.workcell import DEFAULT_WORKCELL, Workcell

#: A plan moving less than this between forecast frames (rad, largest joint) is at rest.
_REST = 1e-6


@dataclass(frozen=True)
class Verdict:
    """One candidate set's check, per candidate: ``clearance`` ``(N,)`` m, the smallest
    inflated-capsule distance over the frames in which the plan moves (> 0: no contact with a
    moving robot within the margins; the hard test); ``parked`` ``(N,)`` m, the same over the
    frames after it has come to rest, with the parked margins (> 0: the likely forecast leaves
    the stopped robot alone; inf when the plan never rests); and the limb and link of each
    candidate's tightest moving pair."""

    clearance: np.ndarray
    parked: np.ndarray
    settle: np.ndarray
    """``(N,)`` m: ``parked`` over the first ``ShieldConfig.settle_s`` of rest only."""
    limb: tuple[str, ...]
    link: tuple[str, ...]
    pfl_frames: np.ndarray | None = None
    """``(N,)`` frames whose forecast contact passed as under the PFL limits
    (``contact="pfl"`` only; None otherwise)."""


def pfl_contact_clear(limbs: np.ndarray, limb_velocities: np.ndarray, limb_radii: np.ndarray,
                      links: np.ndarray, link_velocities: np.ndarray, link_radii: np.ndarray,
                      fraction: float = 1.0, contact: ContactConfig = ContactConfig(),
                      workcell: Workcell = DEFAULT_WORKCELL) -> np.ndarray:
    """Whether each of ``M`` forecast frames' contacts all stay under the PFL limits.

    Args:
        limbs: ``(M, L, 2, 3)`` limb capsule axes, m; ``limb_velocities`` the same shape, m/s.
        limb_radii: ``(M, L)`` limb radii, m, inflated by the shield's margins and clearance:
            every pair closer than these touches.
        links: ``(M, K, 2, 3)`` robot capsule axes, m; ``link_velocities`` the same shape,
            m/s (velocities of the end points; a point between them is interpolated, exact for
            a rigid link's axis); ``link_radii`` ``(K,)``.
        fraction: share of the region's permissible energy a contact may transfer.

    Every touching pair (inflated distance <= 0) is judged as a contact of its body region
    (:func:`hrc_env.contact.limb_region`) along the normal between the closest axis points
    (robot -> limb; where they cross, the relative velocity's direction). The closing speed is
    ``max(n.(v_robot - v_limb), n.v_robot)``: the forecast limb's motion may add to the robot's
    but is never trusted to take speed off it. The energy is ``1/2 m_H v^2``, i.e. the robot's
    effective mass taken as infinite (the reduced mass at most the region's own mass, the most
    conservative value; exact masses would need a MuJoCo solve per pair). The quasi-static
    limit applies where the limb could be clamped: its inflated capsule's bounding box within
    ``contact.clamp_distance`` of the bench slab (with ``contact.require_opposed``, a limb
    wholly above the top only when the robot pushes down) or its inflated capsule within that
    distance of a second robot capsule (any side). Both tests err towards clamped. One
    distance call for all frames and pairs; no loop.
    """
    limbs = np.asarray(limbs, dtype=np.float64)
    links = np.asarray(links, dtype=np.float64)
    m, nl = limbs.shape[:2]
    radii = np.asarray(limb_radii, dtype=np.float64)
    dist = capsule_distances(limbs, np.zeros(nl), links, link_radii) - radii[:, :, None]
    fi, li, ki = np.nonzero(dist <= 0.0)                                   # touching pairs
    if fi.size == 0:
        return np.ones(m, dtype=bool)
    a, b = limbs[fi, li], links[fi, ki]                                    # (P, 2, 3)
    s, t = segment_closest_points(a[:, 0], a[:, 1], b[:, 0], b[:, 1])
    lerp = lambda x, u: x[:, 0] + u[:, None] * (x[:, 1] - x[:, 0])  # noqa: E731
    v_robot = lerp(np.asarray(link_velocities, dtype=np.float64)[fi, ki], t)
    v_limb = lerp(np.asarray(limb_velocities, dtype=np.float64)[fi, li], s)
    gap = lerp(a, s) - lerp(b, t)
    norm = np.linalg.norm(gap, axis=1)
    rel = v_robot - v_limb
    fallback = rel / np.maximum(np.linalg.norm(rel, axis=1), 1e-12)[:, None]
    normal = np.where((norm > 1e-9)[:, None], gap / np.maximum(norm, 1e-9)[:, None], fallback)
    robot_speed = np.einsum("pi,pi->p", normal, v_robot)
    closing = np.maximum(np.einsum("pi,pi->p", normal, rel), robot_speed)
    region = limb_region(li, s)
    energy = transferred_energy(REGION_MASS[region], closing)
    over_pair = energy > fraction * REGION_TRANSIENT[region]
    # Only pairs between the quasi-static and the transient limit depend on clamping.
    between = np.flatnonzero(~over_pair & (energy > fraction * REGION_QUASI_STATIC[region]))
    if between.size:  # clamped by the bench, or by a second robot capsule near the same limb
        p, r = a[between], radii[fi[between], li[between]]
        clamped = _near_bench(p, r, contact.clamp_distance, workcell)
        if contact.require_opposed:  # a limb lying on the top is pinned only by a downward push
            on_top = p[:, :, 2].min(axis=1) - r >= workcell.table_height - 1e-9
            clamped &= ~on_top | (normal[between, 2] < 0.0)
        near = dist[fi[between], li[between]] <= contact.clamp_distance    # (B, K)
        clamped |= near.sum(axis=1) > 1  # the touched capsule itself is always near
        over_pair[between] = clamped
    over = np.zeros(m, dtype=bool)
    np.logical_or.at(over, fi, over_pair)
    return ~over


def _near_bench(segments: np.ndarray, radii: np.ndarray, distance: float,
                workcell: Workcell) -> np.ndarray:
    """``(P,)`` whether capsules ``(P, 2, 3)`` of ``radii`` come within ``distance`` of the
    bench slab, by their bounding boxes: never misses a capsule that is that close (it may
    call one close that is not, near the slab's corners: conservative), and costs a few array
    operations instead of :func:`hrc_env.contact.bench_contact`'s sampling."""
    centre, half = bench_box(workcell)
    pad = (np.asarray(radii, dtype=np.float64) + distance)[:, None]
    low = segments.min(axis=1) - pad
    high = segments.max(axis=1) + pad
    return np.all((low <= centre + half) & (high >= centre - half), axis=1)


class FailsafeShield:
    """Chooses each step's command by verifying candidate plans against the forecast.

    Args:
        config: a :class:`~hrc_env.safety.shield.ShieldConfig` (its failsafe fields).
        robot: the kinematic model (``link_capsules``, ``capsule_radii``, ``capsule_names``).
        times: ``(H,)`` look-ahead of the forecast frames, s (frame k at ``times[k]``).
        margins: ``(H, 17)`` calibrated margin of each limb at each look-ahead, m (at
            ``config.alpha``), for the frames in which a candidate plan still moves: the fixed
            margins, used on every step that :meth:`decide` is not given per-step margins.
            ``(H, 17 m)`` for a forecast of ``m`` bodies side by side (``(H, 15 m, 3)``, a
            :class:`~hrc_env.safety.layer.UnionForecaster`): body b's limbs are columns
            ``17 b .. 17 b + 16``, each inflated by its own forecaster's margins.
        parked_margins: the same at ``config.parked_alpha``, for the frames after a candidate
            plan has come to rest (default: ``margins``).
        workcell: the bench (for the clamping test of ``config.contact == "pfl"``).

    Per-step margins (locally weighted calibration: small while the operator is still, large
    while they move) reach the check through ``decide(..., margins=(moving, parked))``.
    """

    def __init__(self, config, robot, times: np.ndarray, margins: np.ndarray,
                 parked_margins: np.ndarray | None = None,
                 workcell: Workcell = DEFAULT_WORKCELL) -> None:
        self.config = config
        self.workcell = workcell
        self.pfl = getattr(config, "contact", "none") == "pfl"
        self.robot = robot
        self.times = np.asarray(times, dtype=float)
        self.dt = float(self.times[0])
        # The base capsule never moves: no command changes its clearance, so it is left out of
        # the check (contact with it is contact with a stopped robot part, counted by the env).
        keep = np.array([n != "base" for n in robot.capsule_names])
        self._links = np.flatnonzero(keep)
        self.link_radii = np.asarray(robot.capsule_radii, dtype=np.float64)[keep]
        self.link_names = tuple(n for n, k in zip(robot.capsule_names, keep) if k)
        n_limbs = np.shape(margins)[-1] if np.ndim(margins) == 2 else len(LIMB_NAMES)
        self.bodies = max(1, n_limbs // len(LIMB_NAMES))
        if self.pfl and self.bodies > 1:
            raise ValueError("contact='pfl' needs the forecast of one body, got margins of "
                             f"{self.bodies} bodies")
        self._joint_map = bodies_axis_map(self.bodies)
        self.margins = self._checked(margins)
        parked = self.margins if parked_margins is None else self._checked(parked_margins)
        self.parked_margins = parked
        # Inflated limb radii per look-ahead frame, while moving and once at rest: the capsules
        # a candidate plan must stay clear of.
        base = np.tile(LIMB_RADII, self.bodies)[None, :] + float(config.clearance)
        self._base_radii = base
        self._limb_radii = np.stack([base + self.margins, base + parked])
        self._settle_frames = int(round(config.settle_s / self.dt))
        self.reset()

    def _checked(self, margins) -> np.ndarray:
        margins = np.asarray(margins, dtype=np.float64)
        limbs = len(LIMB_NAMES) * self.bodies
        if margins.shape != (len(self.times), limbs) or \
                not np.all(np.isfinite(margins)) or np.any(margins < 0):
            raise ValueError(f"margins must be finite, >= 0 and of shape ({len(self.times)}, "
                             f"{limbs}), got {margins.shape}")
        return margins

    def step_radii(self, margins) -> np.ndarray:
        """``(2, H, 17)`` inflated limb radii (moving, parked) from this step's margins
        ``(moving (H, 17), parked (H, 17))`` or one ``(2, H, 17)`` array (checked: finite,
        >= 0, of the right shape; 17 x ``bodies`` limbs for several forecast bodies)."""
        m = np.asarray(margins, dtype=np.float64)
        shape = (2, len(self.times), len(LIMB_NAMES) * self.bodies)
        if m.shape != shape or not np.isfinite(m).all() or (m < 0).any():
            raise ValueError(f"per-step margins must be finite, >= 0 and of shape {shape}, got "
                             f"{m.shape}")
        return self._base_radii[None] + m

    def margins_ahead(self, frames: int, margins=None) -> np.ndarray:
        """``(2, H, 17)`` this step's margins (``margins``, or the fixed ones for None) read
        ``frames`` further ahead, the last frames holding the horizon's end: those of a
        forecast read as far ahead (:func:`hrc_env.sensor.read_ahead`)."""
        from hrc_env.sensor import ahead

        pair = np.stack([self.margins, self.parked_margins]) if margins is None else \
            np.asarray(margins, dtype=np.float64)
        return pair[:, ahead(len(self.times), int(frames))]

    def reset(self) -> None:
        """A new episode: counters and mode cleared (the path it backs off along is the
        program's, reset with it)."""
        self.interventions = 0
        self.pfl_passes = 0
        """Decisions whose chosen plan passed only under the PFL limits (a forecast contact)."""
        self._mode = "nominal"

    # ------------------------------------------------------------------ geometry
    def check(self, forecast: np.ndarray, plans: np.ndarray,
              limb_radii: np.ndarray | None = None, q0: np.ndarray | None = None,
              operator_now: np.ndarray | None = None) -> Verdict:
        """Clearance of each candidate plan ``(N, H, 7)`` against ``forecast`` ``(H, 15, 3)``:
        one batched forward-kinematics call and one distance call for all N x H frames.
        ``limb_radii``: ``(2, H, 17)`` inflated limb radii of this step (:meth:`step_radii`);
        None: the fixed margins'. With ``contact="pfl"``, ``q0`` ``(7,)`` (the joints the plans
        start from) and ``operator_now`` ``(15, 3)`` (the frame before the forecast) give the
        first frame's robot and limb velocities (without them: the second frame's backward
        difference); a frame in contact counts as clear when :func:`pfl_contact_clear` says
        so."""
        return check_batch([(self, forecast, plans, limb_radii, q0, operator_now)])[0]

    def _pfl_clear(self, forecast, plans, caps, radii, touched, q0, operator_now) -> np.ndarray:
        """:func:`pfl_contact_clear` of the flat frames ``touched`` (indices into N x H) of
        the candidate ``plans`` (their capsules ``caps`` ``(N*H, K, 2, 3)``, inflated limb
        radii ``radii`` ``(N*H, L)``)."""
        n, h = plans.shape[:2]
        cand, frame = np.divmod(touched, h)
        segs = limb_segments(np.asarray(forecast, dtype=np.float64))          # (H, L, 2, 3)
        before = limb_segments(np.asarray(operator_now, dtype=np.float64))[None] \
            if operator_now is not None else 2.0 * segs[:1] - segs[1:2]
        limb_v = np.diff(np.concatenate([before, segs]), axis=0) / self.dt
        # The robot a frame earlier: the previous planned frame, or q0 before the first.
        prev_q = plans[cand, np.maximum(frame - 1, 0)]
        first = frame == 0
        if first.any():
            prev_q = prev_q.copy()
            if q0 is not None:
                prev_q[first] = np.asarray(q0, dtype=np.float64)
            else:  # mirror the second frame: the same speed as from frame 0 to frame 1
                prev_q[first] = 2.0 * plans[cand[first], 0] - plans[cand[first], 1]
        prev = self.robot.link_capsules(prev_q)[:, self._links]
        link_v = (caps[touched] - prev) / self.dt
        return pfl_contact_clear(segs[frame], limb_v[frame], radii[touched], caps[touched],
                                 link_v, self.link_radii, self.config.pfl_fraction,
                                 workcell=self.workcell)

    # ------------------------------------------------------------------ candidates
    def _go_then_brake(self, program, speed: float) -> np.ndarray:
        """``speed`` for one step (ending any back-off), then the jerk-limited stop; for speed
        0 the stop right away (a back-off in progress brakes where it is)."""
        if speed <= 0.0:
            return program.branch().stop().sample(self.times)
        branch = program.branch().command(speed).cancel_retreat()
        first = branch.sample(self.times[:1])
        rest = branch.stop().sample(self.times[1:] - self.dt)
        return np.concatenate([first, rest])

    def _retreat(self, program, q_back: np.ndarray) -> np.ndarray:
        return program.branch().retreat(q_back, self.config.retreat_speed).sample(self.times)

    # ------------------------------------------------------------------ decision
    def decide(self, forecast: np.ndarray, requested: float, program,
               margins=None, operator_now: np.ndarray | None = None) -> SafetyCommand:
        """The command for this step, given the forecast ``(H, 15, 3)`` of the operator (world
        frame), the agent's requested speed command (negative: back off along the path), the
        robot program (read through its branch API and path memory only) and ``margins``:
        this step's limb margins ``(moving, parked)``, each ``(H, 17)`` m (None: the fixed
        margins given at construction); ``operator_now`` ``(15, 3)``, the frame before the
        forecast, gives the PFL test (``contact="pfl"``) its first limb velocities."""
        return run_checks(self.decide_steps(forecast, requested, program, margins, operator_now))

    def decide_steps(self, forecast: np.ndarray, requested: float, program, margins=None,
                     operator_now: np.ndarray | None = None):
        """:meth:`decide` as a generator: it yields each geometry check it needs as
        ``(shield, forecast, plans, limb_radii, q0, operator_now)`` (a :func:`check_batch`
        request) and is sent back its :class:`Verdict`; it
        returns the command. :func:`run_checks` runs one; a vector env runs many with one
        :func:`check_batch` per round, so the same decision code serves both."""
        cfg = self.config
        radii, margin = self._radii_and_margin(margins)
        q0 = program.q if self.pfl else None
        if requested < 0.0:  # the agent backs off along the path: verified like a request
            target = program.reverse_target()
            if target is not None:
                plan = program.branch().retreat(target, -requested).sample(self.times)
                back = yield self, forecast, plan[None], radii, q0, operator_now
                if back.clearance[0] > 0.0 and back.settle[0] > 0.0:
                    return self._command("nominal", -requested, float(back.clearance[0]), margin)
            requested = 0.0  # not clear (or nothing to retrace): decide as for a stop request
        if requested > 0.0:
            first = yield (self, forecast, self._go_then_brake(program, requested)[None], radii, q0,
                           operator_now)
            if first.clearance[0] > 0.0 and first.settle[0] > 0.0:
                return self._command("nominal", requested, float(first.clearance[0]), margin,
                                     pfl=first.pfl_frames is not None and first.pfl_frames[0] > 0)
        speeds = [requested * f for f in cfg.speed_fractions
                  if requested * f >= program.planner.config.min_speed_scale]
        plans = [self._go_then_brake(program, s) for s in speeds]
        plans.append(self._go_then_brake(program, 0.0))
        verdict = yield self, forecast, np.asarray(plans), radii, q0, operator_now
        ns = len(speeds)
        braking_clear = bool(verdict.clearance[ns] > 0.0)
        for i in range(ns):  # fastest slowed request first
            if verdict.clearance[i] > 0.0 and verdict.settle[i] > 0.0:
                return self._command("slow", speeds[i], float(verdict.clearance[i]), margin,
                                     verdict, i)
        if braking_clear and verdict.parked[ns] > 0.0:  # braking now is clear, and so is resting
            mode = "stop" if requested > 0.0 else "nominal"
            return self._command(mode, 0.0, float(verdict.clearance[ns]), margin, verdict, ns)
        # Braking now would be touched (moving, or once at rest): a third check, of backing
        # off. The nearest back-off that is clear while moving and at rest; else braking if it
        # is clear while moving; else the plan of most clearance among braking and the
        # back-offs (best effort). Each candidate's verdict is its own, so checking the
        # back-offs only now decides as one check of all candidates would.
        targets, index = program.path.targets(cfg.retreat_distances)
        if program.retreating and program.planner.detour_q is not None:
            targets = np.concatenate([program.planner.detour_q[None], targets])
            index = np.concatenate([[-1], index])
        k = -1  # index of the chosen back-off; -1: braking
        if len(targets):
            back = yield (self, forecast, np.asarray([self._retreat(program, q) for q in targets]),
                          radii, q0, operator_now)
            good = np.flatnonzero((back.clearance > 0.0) & (back.parked > 0.0))
            if good.size:
                k = int(good[0])
            elif not braking_clear:
                k = int(np.argmax(np.concatenate([verdict.clearance[ns:ns + 1],
                                                  back.clearance]))) - 1
        if k < 0:
            mode = "stop" if requested > 0.0 or not braking_clear else "nominal"
            return self._command(mode, 0.0, float(verdict.clearance[ns]), margin, verdict, ns)
        if index[k] >= 0:
            program.path.truncate(int(index[k]))
        return self._command("retreat", cfg.retreat_speed, float(back.clearance[k]), margin,
                             back, k, retreat_q=targets[k])

    def _radii_and_margin(self, margins) -> tuple[np.ndarray, float]:
        """This step's inflated limb radii ``(2, H, 17)`` and the reported margin (the largest
        moving-frame limb margin at the horizon's end, m)."""
        if margins is None:
            return self._limb_radii, float(self.margins[-1].max())
        return self.step_radii(margins), float(np.asarray(margins[0])[-1].max())

    def _command(self, mode: str, speed: float, clearance: float, margin: float,
                 verdict: Verdict | None = None, i: int = 0,
                 retreat_q: np.ndarray | None = None, pfl: bool = False) -> SafetyCommand:
        if mode != "nominal" and self._mode == "nominal":
            self.interventions += 1
        self._mode = mode
        reason = ""
        if verdict is not None:
            pfl = pfl or bool(verdict.pfl_frames is not None and verdict.pfl_frames[i] > 0)
            state = "clear" if clearance > 0 else "not clear"
            reason = (f"{mode}: {verdict.limb[i]} vs {verdict.link[i]}, {state} by "
                      f"{clearance:.3f} m with margins")
        if pfl:
            self.pfl_passes += 1
            reason = (reason + "; " if reason else "") + \
                "a forecast contact passed under the PFL limits"
        return SafetyCommand(speed_cap=float(speed), mode=mode, reason=reason,
                             retreat_q=retreat_q, clearance=clearance, margin=margin)

    @property
    def mode(self) -> str:
        return self._mode


def check_batch(requests) -> list[Verdict]:
    """The :class:`Verdict` of each ``(shield, forecast (H, 15, 3), plans (N, H, 7))`` request:
    :meth:`FailsafeShield.check` of many candidate sets (the envs of a vector env) with one
    forward-kinematics call, one distance call and one set of array operations for all of them.
    The shields must share one robot geometry and configuration (as the envs of one vector env
    do); each frame's distance is computed as in a check of its own. A request may carry a
    fourth item, its own ``(2, H, 17)`` inflated limb radii (moving, parked), in place of the
    shield's fixed ones (None: the fixed ones), and for ``contact="pfl"`` a fifth and sixth,
    the joints the plans start from and the operator's frame before the forecast (see
    :meth:`FailsafeShield.check`)."""
    requests = [tuple(r) + (None,) * (6 - len(r)) for r in requests]
    shield = requests[0][0]
    counts = [len(r[2]) for r in requests]
    plans = np.concatenate([r[2] for r in requests]) if len(requests) > 1 else requests[0][2]
    plans = np.ascontiguousarray(plans, dtype=np.float64)
    n, h = plans.shape[:2]
    caps = shield.robot.link_capsules(plans.reshape(n * h, 7))
    owner = np.repeat(np.arange(len(requests)), counts) if len(requests) > 1 else \
        np.zeros(n, dtype=np.intp)
    # A frame is "at rest" when the plan no longer moves from it to the horizon's end: the
    # moving frames are a prefix of each plan, of length ``rest_start``.
    rest_start = _moving_prefix(plans, _REST)
    own = [r[3] for r in requests]
    if all(r is None for r in own):
        radii, radius_of = shield._limb_radii[None], np.zeros(n, dtype=np.intp)
    else:  # per-request (moving, parked) radii: (R, 2, H, 17)
        radii = np.stack([shield._limb_radii if r is None else np.asarray(r, float) for r in own])
        radius_of = owner
    dist, pair = swept_separations(stack_batch([r[1] for r in requests]), shield._joint_map, owner,
                                   radii, radius_of, rest_start, caps, shield._links,
                                   shield.link_radii)
    pfl_frames = None
    if shield.pfl:
        moving = np.arange(h)[None, :] < rest_start[:, None]
        chosen = radii[radius_of]                                         # (N, 2, H, 17)
        flat_radii = np.where(moving[..., None], chosen[:, 0], chosen[:, 1])
        pfl_frames = _pass_pfl_contacts(requests, counts, plans, caps[:, shield._links],
                                        flat_radii, dist)
    clearance, worst, parked, settled = _verdict_minima(dist, rest_start,
                                                        shield._settle_frames)
    tight = pair[np.arange(n), worst].tolist()
    nk = len(shield.link_names)
    limbs = [LIMB_NAMES[(i // nk) % len(LIMB_NAMES)] for i in tight]
    links = [shield.link_names[i % nk] for i in tight]
    out, start = [], 0
    for count in counts:
        part = slice(start, start + count)
        out.append(Verdict(clearance[part], parked[part], settled[part], tuple(limbs[part]),
                           tuple(links[part]), None if pfl_frames is None else pfl_frames[part]))
        start += count
    return out


@numba.njit(cache=True, nogil=True)
def _moving_prefix(plans, rest):  # pragma: no cover  (compiled; numba hides it from coverage)
    # (N,) moving frames of each plan (N, H, 7), a prefix: if frame k is the last to differ
    # from its predecessor by more than ``rest`` (largest joint), frames 0..k-1 move and k is
    # the first at rest, except at the horizon's end (k = H - 1), which counts as moving.
    n, h, j = plans.shape
    out = np.zeros(n, dtype=np.intp)
    for i in range(n):
        for k in range(h - 1, 0, -1):
            moved = False
            for d in range(j):
                if abs(plans[i, k, d] - plans[i, k - 1, d]) > rest:
                    moved = True
                    break
            if moved:
                out[i] = k + 1 if k == h - 1 else k
                break
    return out


@numba.njit(cache=True, nogil=True)
def _verdict_minima(dist, rest_start, settle_frames):  # pragma: no cover  (compiled)
    # Per plan: the smallest distance over its moving frames (inf: none) and the first frame
    # holding it (0: none), over its frames at rest, and over the first settle_frames of rest.
    n, h = dist.shape
    clearance = np.full(n, np.inf)
    worst = np.zeros(n, dtype=np.intp)
    parked = np.full(n, np.inf)
    settled = np.full(n, np.inf)
    for i in range(n):
        m = rest_start[i]
        for k in range(h):
            d = dist[i, k]
            if k < m:
                if d < clearance[i]:
                    clearance[i], worst[i] = d, k
            else:
                parked[i] = min(parked[i], d)
                if k < m + settle_frames:
                    settled[i] = min(settled[i], d)
    return clearance, worst, parked, settled


def _pass_pfl_contacts(requests, counts, plans, caps, radii, dist) -> np.ndarray:
    """``contact="pfl"``: mark the touching frames (``dist`` <= 0) whose contacts all stay
    under the PFL limits as clear (``dist`` set to inf, in place), one request (one env) at a
    time; the ``(N,)`` count of such frames per candidate."""
    n, h = dist.shape
    pfl_frames = np.zeros(n, dtype=np.intp)
    flat_radii = radii.reshape(n * h, -1)
    start = 0
    for (shield, forecast, _, _, q0, operator_now), count in zip(requests, counts):
        rows = slice(start * h, (start + count) * h)
        touched = np.flatnonzero(dist[start:start + count] <= 0.0)
        if touched.size:
            ok = shield._pfl_clear(forecast, plans[start:start + count], caps[rows],
                                   flat_radii[rows], touched, q0, operator_now)
            dist[start:start + count].flat[touched[ok]] = np.inf
            pfl_frames[start:start + count] = np.bincount(touched[ok] // h, minlength=count)
        start += count
    return pfl_frames


def run_checks(steps):
    """Run a :meth:`FailsafeShield.decide_steps` generator, answering each check it yields by
    itself; its command."""
    try:
        request = next(steps)
        while True:
            request = steps.send(check_batch([request])[0])
    except StopIteration as done:
        return done.value


__all__ = ["FailsafeShield", "PathMemory", "Verdict", "check_batch", "pfl_contact_clear",
           "run_checks"]
