"""Fixed tunables of the procedural operator: body proportions (fractions of stature),
stance, posture limits, task geometry, timing of every action and postural sway.

They are assumptions or literature values, documented one per line; what a user may change
lives in :class:`~hrc_env.motion.procedural.config.ProceduralConfig`.
"""

from __future__ import annotations

import numpy as np

# --- Body proportions, fractions of stature (Drillis & Contini 1966, via Winter 2009) ----------
ANKLE_HEIGHT = 0.039
SHANK = 0.246  # knee 0.285 - ankle 0.039
THIGH = 0.245  # hip 0.530 - knee 0.285
SHOULDER_ABOVE_HIP = 0.288  # shoulder 0.818 - hip 0.530
UPPER_ARM = 0.186
FOREARM = 0.146
HIP_JOINT_WIDTH = 0.105  # between hip joint centres (about 0.55 of the 0.191 hip breadth)
SHOULDER_JOINT_WIDTH = 0.22  # between shoulder joint centres (CMU subject 62: 368 mm / 1.6 m)
NECK_ABOVE_SHOULDERS = 0.03  # CHICO's neck point sits a little above the shoulder line
NOSE_FORWARD = 0.055  # nose ahead of the neck point
NOSE_UP = 0.07  # nose (about 0.91) above the neck point (about 0.85)
PROPORTION_CLIP = 0.1  # per-segment variation is clipped to +-10 % of the standard share

# --- Posture and kinematics ---------------------------------------------------------------------
STANCE_WIDER = (0.01, 0.07)  # each ankle this much further out than its hip (m)
STAGGER = 0.06  # one foot up to this far ahead of the other (m)
LEG_SLACK = 0.99  # standing hip-ankle distance / leg length: relaxed knees (about 16 deg)
LEG_MAX_EXTENSION = 0.999  # the pelvis drops rather than let a leg straighten past this
ARM_MAX_EXTENSION = 0.995  # wrist targets further than this x arm length fall short
ELBOW_MAX_FLEXION = np.deg2rad(145.0)  # anatomical limit; closer targets are pushed out
ARM_POLE = (-0.2, -0.6, -1.0)  # right-elbow swivel direction (forward, left, up): down, out
KNEE_POLE = (1.0, -0.15, 0.0)  # right-knee direction (forward, left, up): forward, slightly out
KNEE_TURN_FOLLOW = 0.5  # the knees turn half as far as the trunk (the feet stay put)
LEAN_GRID = 48  # lean angles tried when solving the posture of a keyframe
TURN_FOLLOW_ONE_HAND = 0.6  # trunk yaw / target azimuth for one-handed reaches
TURN_FOLLOW_TWO_HANDS = 0.95  # ... for two-handed carries: the body faces the load
HEAD_YAW_MAX = np.deg2rad(60.0)
HEAD_PITCH_MAX = np.deg2rad(35.0)  # below atan(nose_up/nose_forward) = 52 deg: nose over neck
HEAD_PITCH_FOLLOW = 0.5  # head pitch (world) per unit trunk lean
HEAD_PITCH_TASK = np.deg2rad(15.0)  # extra downward gaze while the hands work

# Rest ("ready") wrist, relative to the shoulder in the yaw-turned trunk frame, in arm lengths.
REST_WRIST = (0.45, -0.08, -0.65)  # forward, left, up (right hand; the left is mirrored)
HANDS_ON_BENCH_P = 0.35  # chance that a wait is spent with both hands on the bench edge
FIDGET = 0.04  # rms of the small hand repositioning while waiting (m)
FIDGET_EVERY = (0.8, 1.6)  # seconds between those repositionings
LEFT_HAND_P = 0.3  # chance that a one-handed pick and place is done with the left hand

# --- Hands on things ----------------------------------------------------------------------------
WRIST_ABOVE_SURFACE = 0.05  # wrist centre above a surface the hand touches (m)
APPROACH_HEIGHT = 0.10  # a hand comes down onto a part from this far above it (m)
WRIST_CLEARANCE = 0.035  # wrists stay above bench top + this over the bench (m) ...
CLEARANCE_RAMP = 0.08  # ... from this far in from its edge (a smooth ramp, no jumps)
TWO_HAND_GRIP = 0.14  # half the distance between the hands on a heavy tile (m)
ITEM_HOLD = 0.14  # the left hand steadies the hammered item this far left of the impact (m)
HANDS_ON_EDGE = (0.06, 0.18)  # idle wrists on the bench: in from its edge, out from the midline
TILE_INSET = 0.04  # polishing strokes run this far in from the tile's border (m)
TILE_HOLD_INSET = 0.06  # the holding hand sits this far in from the tile's near edge (m)
ROBOT_BASE_CLEARANCE = 0.18  # hands stay this far (horizontally) from the robot's base axis (m)
SCATTER = 0.03  # drop points and shelf places scatter within this radius (m)
IMPACT_SCATTER = 0.015  # hammer blows land within this radius (m)
CARRY_LIFT = 0.12  # a carried tile is lifted this far above the bench (m)

# --- Timing (seconds, before tempo scaling) ----------------------------------------------------
MIN_MOVE = 0.12
GRASP_DWELL = (0.15, 0.45)
PRECISION_DWELL = (0.35, 0.8)
RELEASE_DWELL = (0.08, 0.25)
HEAVY_TEMPO = 0.8  # heavy tiles are moved this much slower
GLANCE_P = 0.5  # chance of a glance at the robot during a wait
GLANCE_FRACTION = (0.6, 1.0)  # the head turns this fraction of the way to the robot
PREC_ROBOT_WAIT = (2.5, 5.0)  # the robot lays out four pieces
HAMMER_PEAK_SPEED = (1.3, 1.8)  # wrist, m/s (recorded hammering peaks about 1.9 m/s)
HAMMER_BACKSWING = 1.7  # backswing time / strike time
HAMMER_HITS = (5, 12)
HAMMER_CONTACT = 0.04  # the hammer rests on the item this long after a blow (s)
HAMMER_PAUSE = (0.8, 2.5)
HAMMER_RAISE = (0.08, 0.20)  # wrist at the top of a swing from impact: toward operator, up (m)
POLISH_HALF_STROKE = (0.3, 0.5)
POLISH_STROKES = (6, 14)
POLISH_AMPLITUDE = (0.10, 0.22)
POLISH_INSPECT_P = 0.3
POLISH_TWO_HANDED_P = 0.35  # chance a border section is scrubbed with both hands on the sponge
POLISH_HAND_GAP = 0.09  # left wrist beside the right on a two-handed sponge (m)
POLISH_INSPECT = (0.8, 2.0)
LIFT_OVER_P = 0.5  # chance a shelf reach arcs over the robot instead of going straight
LIFT_ARC = 0.15  # height of that arc above the straight path (m)
LIFT_RETRACT = 0.15  # the hand comes down from the shelf this far ahead of the straight path (m)

# --- Postural sway (rms amplitude per channel; 3 sinusoids each) -------------------------------
SWAY_COMPONENTS = 3
SWAY_FREQ = (0.08, 0.5)  # Hz, trunk and head
HAND_SWAY_FREQ = (0.15, 1.0)  # Hz: hands fidget faster than the trunk sways
TRUNK_SWAY = (np.deg2rad(2.0), np.deg2rad(1.5), np.deg2rad(1.0), 0.008, 0.012, 0.004,
               np.deg2rad(5.0), np.deg2rad(3.0))
HAND_SWAY = 0.010  # m

TRUNK_CHANNELS = ("yaw", "pitch", "roll", "forward", "left", "drop", "head_yaw", "head_pitch")
CH = {name: i for i, name in enumerate(TRUNK_CHANNELS)}
