"""Vicon Tracker CSV exports ("Objects" layout) of upper-body rigid bodies, as in the TUM
human-robot-animations recordings.

File layout: a UTF-8 BOM and ``Objects``; the frame rate; object names, one every 6 columns
(``Global Angle collar:collar``, ...); ``Frame,Sub Frame,RX,RY,RZ,TX,TY,TZ,...``; units; then
one row per frame: frame number, sub frame, and per object RX, RY, RZ (rad) and TX, TY, TZ (mm,
lab frame, z up). An empty field means the object was occluded.

Loading: positions mm -> m; objects map onto CHICO joints by name (:data:`OBJECT_JOINTS`; the
``head`` object is a head-top cluster, not CHICO's nose, and ``hip`` sits at the waist); gaps of
at most ``max_interpolated_rows`` rows are interpolated, longer ones are filled but marked
invalid and listed in ``metadata["gaps"]``; the frame rate (100 Hz) is resampled to 25 fps; the
recording is placed in the workcell (default ``"operator"``: the mean pelvis on the operator's
place, the lab's +y, which the subject faces, along the operator's facing, and the lab origin's
table surface on the bench top; ``"origin"`` keeps the lab's relation to its robot instead, see
:mod:`hrc_env.motion.placement`); legs, never recorded, are filled in
(:class:`~hrc_env.motion.processing.SyntheticLegs`, fitted so the feet stand on the floor) and
marked invalid.

Spec: ``vicon:PATH.csv`` with options ``placement=none|origin|operator``.
"""

from __future__ import annotations

import io
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hrc_env.errors import MotionError, choices
from hrc_env.motion import register_source, regular_file
from hrc_env.motion.base import CHICO_FPS, Motion
from hrc_env.motion.placement import PlacementConfig, compute_placement, placed_loader
from hrc_env.motion.processing import SyntheticLegs, fill_gaps, resample, synthesize_legs
from hrc_env.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS

#: Vicon object name -> CHICO joint it stands for.
OBJECT_JOINTS: dict[str, str] = {
    "hip": "pelvis",
    "head": "nose",
    "collar": "neck",
    "right_shoulder": "r_shoulder",
    "right_elbow": "r_elbow",
    "right_hand": "r_wrist",
    "left_shoulder": "l_shoulder",
    "left_elbow": "l_elbow",
    "left_hand": "l_wrist",
}
COLUMNS_PER_OBJECT = 6
"""RX, RY, RZ, TX, TY, TZ."""
POSITION_COLUMNS = slice(3, 6)
LEADING_COLUMNS = 2
"""Frame and Sub Frame."""
HEADER_LINES = 5
MAX_SKIPPED_FRAMES = 10_000
"""Frame numbers may skip (those rows count as occluded), but not by more than this in all."""
MM = 1e-3
PLACEMENTS = ("none", "origin", "operator")
DEFAULT_PLACEMENT = "operator"
#: Direction the subject faces in the Vicon lab frame: +y, towards the robot and the table.
LAB_FACING = np.pi / 2
_EMPTY_FIELD = re.compile(r"(^|,)(?=,|$)", flags=re.MULTILINE)


@dataclass(frozen=True)
class ViconConfig:
    """How a Vicon recording becomes a Motion."""

    fps: float = CHICO_FPS
    """Output frame rate (CHICO's)."""
    max_interpolated_rows: int = 10
    """Longest occlusion gap, in source rows (100 ms at 100 Hz), that is interpolated."""
    gap_margin_rows: int = 5
    """Rows next to a longer gap that are marked invalid as well: the tracker's samples just
    before it loses an object jump (e.g. a 4.7 m/s wrist 'speed' in PickPlaceCloseHuman/1)."""
    legs: SyntheticLegs = field(default_factory=SyntheticLegs)
    """The fill-in for the unrecorded legs."""
    placement: PlacementConfig = field(default_factory=PlacementConfig)
    """Where the recording goes in the workcell (mode None: ``"operator"``)."""


@dataclass(frozen=True)
class ViconTable:
    """The parsed file: positions in metres, NaN where occluded, at the source rate."""

    fps: float
    frames: np.ndarray
    """(T,) frame numbers, contiguous after :func:`parse_vicon_csv` fills holes."""
    positions: np.ndarray
    """(T, 15, 3) m, lab frame; NaN for occluded and unrecorded joints."""
    tracked: np.ndarray
    """(15,) bool: joints the file records."""


def _header(lines: list[str], name: str) -> tuple[float, list[str]]:
    """Frame rate and object names from the 5 header lines; checks the layout."""
    if len(lines) < HEADER_LINES:
        raise MotionError(f"{name}: expected {HEADER_LINES} header lines of a Vicon Tracker "
                          f"'Objects' export, found {len(lines)} lines")
    if lines[0].strip().strip(",") != "Objects":
        raise MotionError(f"{name}: first line must be 'Objects' (a Vicon Tracker objects "
                          f"export), got {lines[0][:40]!r}")
    try:
        fps = float(lines[1].strip().strip(","))
    except ValueError:
        raise MotionError(f"{name}: second line must be the frame rate, got {lines[1][:40]!r}") \
            from None
    if not (np.isfinite(fps) and fps > 0):
        raise MotionError(f"{name}: frame rate must be positive, got {fps}")
    cells = lines[2].split(",")
    names = [cells[i].split(":")[-1].strip()
             for i in range(LEADING_COLUMNS, len(cells), COLUMNS_PER_OBJECT) if cells[i].strip()]
    missing = sorted(set(OBJECT_JOINTS) - set(names))
    if missing:
        raise MotionError(f"{name}: objects {missing} missing from the header; found "
                          f"{choices(names)}, need {choices(OBJECT_JOINTS)}")
    if not lines[3].startswith("Frame,Sub Frame"):
        raise MotionError(f"{name}: line 4 must start 'Frame,Sub Frame', got {lines[3][:40]!r}")
    units = lines[4].split(",")
    for k, obj in enumerate(names):
        if obj in OBJECT_JOINTS:
            start = LEADING_COLUMNS + k * COLUMNS_PER_OBJECT
            cols = range(start + POSITION_COLUMNS.start, start + POSITION_COLUMNS.stop)
            got = {units[c].strip() if c < len(units) else "" for c in cols}
            if got != {"mm"}:
                raise MotionError(f"{name}: object {obj!r} positions must be in mm, units line "
                                  f"says {sorted(got)}")
    return fps, names


def parse_vicon_csv(path: str | Path) -> ViconTable:
    """Read a Vicon Tracker objects CSV into a :class:`ViconTable` (numpy parsing, no row loop)."""
    name = str(path)
    try:
        text = regular_file(path, "Vicon file").read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise MotionError(f"Vicon file {name!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MotionError(f"cannot read Vicon file {name!r}: {exc}") from None
    lines = text.strip().split("\n", HEADER_LINES)
    lines = [ln.rstrip("\r") for ln in lines[:HEADER_LINES]] + lines[HEADER_LINES:]
    fps, names = _header(lines, name)
    body = lines[HEADER_LINES] if len(lines) > HEADER_LINES else ""
    if not body.strip():
        raise MotionError(f"{name}: no data rows after the header")
    num_cols = LEADING_COLUMNS + COLUMNS_PER_OBJECT * len(names)
    try:
        table = np.loadtxt(io.StringIO(_EMPTY_FIELD.sub(r"\1nan", body.replace("\r", ""))),
                           delimiter=",", dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise MotionError(f"{name}: malformed data row ({exc})") from None
    if table.shape[1] != num_cols:
        raise MotionError(f"{name}: data rows have {table.shape[1]} columns, the header "
                          f"declares {num_cols} ({len(names)} objects)")
    frames = table[:, 0]
    if (not np.all(np.isfinite(frames)) or np.any(frames != np.round(frames))
            or np.any(np.diff(frames) <= 0)):
        raise MotionError(f"{name}: frame numbers must be present, whole and increasing")
    skipped = int(frames[-1] - frames[0]) + 1 - len(frames)
    if skipped > MAX_SKIPPED_FRAMES:
        raise MotionError(f"{name}: frame numbers skip {skipped} frames (more than "
                          f"{MAX_SKIPPED_FRAMES}): a corrupt file?")
    if np.any(np.isinf(table)):
        raise MotionError(f"{name}: infinite values in data rows")
    # Missing frame numbers become rows with no data (occlusion), so time stays uniform.
    first = int(frames[0])
    rows = (frames - first).astype(np.intp)
    positions = np.full((rows[-1] + 1, NUM_JOINTS, 3), np.nan)
    tracked = np.zeros(NUM_JOINTS, dtype=bool)
    for k, obj in enumerate(names):
        if obj in OBJECT_JOINTS:
            start = LEADING_COLUMNS + k * COLUMNS_PER_OBJECT
            j = JOINT_INDEX[OBJECT_JOINTS[obj]]
            positions[rows, j] = table[:, start + POSITION_COLUMNS.start: start +
                                       POSITION_COLUMNS.stop] * MM
            tracked[j] = True
    all_frames = np.arange(first, first + positions.shape[0])
    return ViconTable(fps, all_frames, positions, tracked)


def load_vicon(path: str | Path, config: ViconConfig = ViconConfig()) -> Motion:
    """Load a Vicon Tracker CSV as a 25 fps Motion placed in the workcell (see module doc)."""
    table = parse_vicon_csv(path)
    pos, valid, gaps = fill_gaps(table.positions, config.max_interpolated_rows, table.fps,
                                 JOINT_NAMES, table.tracked, config.gap_margin_rows)
    pos, valid = resample(pos, valid, table.fps, config.fps)
    place = compute_placement(config.placement, DEFAULT_PLACEMENT, PLACEMENTS, pos, valid,
                              source_z0=config.placement.workcell.table_height,
                              source_facing=LAB_FACING)
    pos = place.apply(pos)
    pos, legs = synthesize_legs(pos, config.legs, floor_known=place.mode != "none")
    metadata = {
        "file": str(path),
        "dataset": "vicon",
        "task": Path(path).parent.name,
        "source_fps": table.fps,
        "source_units": "mm",
        "source_frames": [int(table.frames[0]), int(table.frames[-1])],
        "gaps": gaps.as_dict(),
        "placement": place.as_dict(),
        "synthetic_joints": list(legs.joints),
        "legs": legs.as_dict(),
        "joint_semantics": {"nose": "head-top marker cluster", "pelvis": "waist-level cluster",
                            "r_wrist/l_wrist": "hand rigid bodies"},
    }
    return Motion(pos, valid, config.fps, f"vicon:{path}", Path(path).parent.name, None, metadata)


register_source("vicon", placed_loader("vicon", load_vicon, ViconConfig))
