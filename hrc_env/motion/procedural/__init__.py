"""A seeded generator of whole-body operator motion for the 7 CHICO actions (no data files).

``load("procedural:hammer:3")`` (or :func:`generate`) builds one clip in three vectorised steps:

1. **Script**: an action script (one small function per CHICO action) lays out keyframes: wrist
   targets at task sites of the workcell (the bay the robot loads, the 30 x 30 cm table, the tile,
   the 1.70 m shelf...), dwell times and optional trunk overrides. Only this step loops in Python,
   once per movement (a few hundred per minute), never per frame.
2. **Interpolate**: every keyframe channel (trunk yaw/pitch/roll, pelvis shift, head, both wrist
   targets) is minimum-jerk interpolated between keyframes (Flash & Hogan, 1985), all frames at
   once, plus a slow postural sway. Movement time grows with distance (Fitts-like law).
3. **Kinematics**: a rigid trunk (pelvis, hips, neck, shoulders) is posed on planted feet, the
   legs and arms are solved by analytic two-link IK with the knees pointing forward and the elbows
   swivelled down and out, so bone lengths are exact and constant within a clip.

The trunk leans and turns only as far as the reach needs: for every keyframe the smallest lean
that brings the active shoulders within ``reach_fraction`` of the arm length of their targets is
found on a grid (vectorised over keyframes), and the trunk turns part of the way to the target.

The seed picks the operator (stature and proportions: the same seed is the same person in every
action) and, together with the action, everything else (timing, targets, placement jitter, tempo).
Segment lengths are fractions of stature from Drillis & Contini (1966), as tabulated in Winter,
*Biomechanics and Motor Control of Human Movement* (4th ed., 2009, Fig. 4.1).

Task sites are not published beyond the paper's prose (appendix of ``seed/paper.tex``); the
placements here are assumptions made so that the operator's hands go where the robot works:
see :class:`TaskSites`. The mapping ``place-hp`` = Prec. P&P and ``place-lp`` = Rnd. P&P is
assumed (CHICO does not document it).

Modules, one job each: :mod:`.config` (action names, :class:`TaskSites`,
:class:`ProceduralConfig`), :mod:`.constants` (fixed tunables), :mod:`.kinematics` (vectorised
helpers), :mod:`.body` (anthropometry and the placed body), :mod:`.sites` (task sites in the
world), :mod:`.script` (the keyframe mini-language), :mod:`.actions` (the seven scripts),
:mod:`.posture` (trunk solver and whole-body pose), :mod:`.generator` (:func:`generate`, spec
parsing), :mod:`.bench` (``python -m hrc_env.motion.procedural``).
"""

from __future__ import annotations

from hrc_env.motion import register_source
from hrc_env.motion.procedural.bench import benchmark
from hrc_env.motion.procedural.body import Anthropometry
from hrc_env.motion.procedural.config import ACTIONS, PAPER_NAMES, ProceduralConfig, TaskSites
from hrc_env.motion.procedural.generator import generate, load_procedural, parse_argument

__all__ = [
    "ACTIONS",
    "PAPER_NAMES",
    "Anthropometry",
    "ProceduralConfig",
    "TaskSites",
    "benchmark",
    "generate",
    "load_procedural",
    "parse_argument",
]

register_source("procedural", load_procedural)
