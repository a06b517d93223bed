"""The CHICO dataset (Sampieri et al., 2022): layout, official split and a safe pickle loader.

A CHICO root holds ``<root>/Sxx/<action>.pkl`` for subjects ``S00``..``S19``. Each file is a
pickled list with one entry per frame at 25 fps: ``frame[0]`` the operator's 15 joints and
``frame[1]`` the robot's 9 points (a chain base -> flange), nested lists of floats in
millimetres, z up, one world frame for both (the release ``chico_3d_skeletons.zip``).

Spec forms (both take options after ``?``: ``placement=none|robot_base``)::

    chico:ROOT/S02/hammer             # the dataset layout: subject and action are checked
    chico:ROOT/S02/place-hp_CRASH     # a collision recording
    chico:/any/where/file.pkl         # an explicit file, e.g. from expand()

Pickle is code: :class:`SafeUnpickler` refuses every global, so only plain containers,
numbers and strings load (and the frame check then wants lists of numbers); a file that would
build any other object, or call anything, is refused, not run.
"""

from __future__ import annotations

import io
import os
import pickle
from dataclasses import replace
from pathlib import Path

import numpy as np

from hrc_env.errors import ConfigError, MotionError, choices
from hrc_env.motion import register_source, regular_file, split_options
from hrc_env.motion.base import CHICO_FPS, Motion
from hrc_env.motion.placement import PlacementConfig, compute_placement
from hrc_env.skeleton import NUM_JOINTS

SUBJECTS: tuple[str, ...] = tuple(f"S{i:02d}" for i in range(20))
ACTIONS: tuple[str, ...] = (
    "hammer", "lift", "place-hp", "place-lp", "polish", "span_heavy", "span_light",
)
#: Actions that also have a ``<action>_CRASH`` collision recording (none for hammer or lift).
CRASH_ACTIONS: tuple[str, ...] = ("place-hp", "place-lp", "polish", "span_heavy", "span_light")
CRASH_SUFFIX = "_CRASH"
#: Every file stem of a subject folder.
FILE_STEMS: tuple[str, ...] = ACTIONS + tuple(a + CRASH_SUFFIX for a in CRASH_ACTIONS)

#: The official split (CHICO code and paper).
SPLITS: dict[str, tuple[str, ...]] = {
    "train": ("S01",) + tuple(f"S{i:02d}" for i in range(5, 18)),
    "val": ("S00", "S04"),
    "test": ("S02", "S03", "S18", "S19"),
}

NUM_ROBOT_POINTS = 9
MM = 1e-3
"""Metres per CHICO unit."""
PLACEMENTS = ("none", "robot_base")
DEFAULT_PLACEMENT = "robot_base"
_OPTIONS = ("placement",)


class SafeUnpickler(pickle.Unpickler):
    """An unpickler that resolves no global at all: only plain data can load.

    Building any object other than lists, tuples, dicts, sets, numbers, strings, bytes, None
    and booleans needs ``find_class`` (opcodes GLOBAL, STACK_GLOBAL, INST, OBJ, EXT*, and
    REDUCE/BUILD need such an object); refusing it here stops code from running.
    """

    def find_class(self, module: str, name: str):
        raise pickle.UnpicklingError(
            f"refusing to load global {module}.{name}: a CHICO file holds only nested lists "
            "of numbers"
        )

    def persistent_load(self, pid):
        raise pickle.UnpicklingError("refusing a persistent id: a CHICO file has none")


def safe_load_pickle(data: bytes, name: str = "<bytes>"):
    """Unpickle ``data`` with :class:`SafeUnpickler`, turning every failure into MotionError."""
    try:
        return SafeUnpickler(io.BytesIO(data)).load()
    except pickle.UnpicklingError as exc:
        raise MotionError(f"{name}: not a plain-data pickle ({exc})") from None
    except (EOFError, ValueError, TypeError, KeyError, IndexError, AttributeError,
            MemoryError, OverflowError) as exc:
        raise MotionError(f"{name}: truncated or malformed pickle ({type(exc).__name__}: "
                          f"{exc})") from None


def split_subjects(split: str) -> tuple[str, ...]:
    """Subjects of the official ``"train"``, ``"val"`` or ``"test"`` split."""
    if split not in SPLITS:
        raise ConfigError(f"unknown CHICO split {split!r}; valid: {choices(SPLITS)}")
    return SPLITS[split]


def split_specs(root: str | os.PathLike, split: str, crash: bool | None = False) -> list[str]:
    """Specs of the files of one split that exist under ``root``, sorted (subject, action).

    Args:
        root: the CHICO root (holding ``S00``...``S19``).
        split: ``"train"``, ``"val"`` or ``"test"``.
        crash: False for the regular recordings (the forecasting benchmark), True for the
            ``_CRASH`` ones only, None for both.
    """
    subjects = split_subjects(split)
    root = Path(root)
    if not root.is_dir():
        raise MotionError(f"CHICO root {str(root)!r} is not a folder")
    if crash is None:
        stems = FILE_STEMS
    else:
        stems = tuple(s for s in FILE_STEMS if s.endswith(CRASH_SUFFIX) == bool(crash))
    return [
        f"chico:{root / subject / stem}"
        for subject in subjects for stem in stems
        if (root / subject / f"{stem}.pkl").is_file()
    ]


def _resolve(path: str) -> tuple[Path, str, str]:
    """File, subject and stem of a spec argument; checks the layout form's names."""
    p = Path(path)
    if p.suffix == ".pkl":
        regular_file(p, "CHICO file")
        subject = p.parent.name if p.parent.name in SUBJECTS else ""
        return p, subject, p.stem
    subject, stem = p.parent.name, p.name
    if subject not in SUBJECTS:
        raise MotionError(f"unknown CHICO subject {subject!r} in {path!r}; write ROOT/Sxx/ACTION "
                          f"with Sxx one of {choices(SUBJECTS)}")
    if stem not in FILE_STEMS:
        raise MotionError(f"unknown CHICO action {stem!r} in {path!r}; valid: "
                          f"{choices(FILE_STEMS)}")
    file = p.with_name(stem + ".pkl")
    if os.path.lexists(file):
        regular_file(file, "CHICO file")  # a pipe or device is refused, not opened
    if not file.is_file():
        folder = file.parent
        present = sorted(f.stem for f in folder.glob("*.pkl")) if folder.is_dir() else []
        where = f"{folder} has {choices(present)}" if present else f"{folder} has no .pkl files"
        raise MotionError(f"CHICO file {str(file)!r} does not exist ({where})")
    return file, subject, stem


def _frames_to_arrays(frames, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(T, 15, 3)`` human and ``(T, 9, 3)`` robot arrays (mm) from the unpickled list."""
    if not isinstance(frames, (list, tuple)) or not frames:
        raise MotionError(f"{name}: expected a non-empty list of frames, got "
                          f"{type(frames).__name__}" + (" (empty)" if frames == [] else ""))
    try:
        # no dtype: numpy keeps a string or None visible (as a str/object array) instead of
        # converting "12.5" silently or failing without saying where
        human = np.array([f[0] for f in frames])
        robot = np.array([f[1] for f in frames])
        numeric = human.dtype.kind in "iuf" and robot.dtype.kind in "iuf"
    except (TypeError, ValueError, IndexError, KeyError) as exc:
        bad, why = _first_bad_frame(frames)
        raise MotionError(f"{name}: frame {bad} is not [human 15x3, robot 9x3] lists of numbers "
                          f"({why or exc})") from None
    if not numeric:
        bad, why = _first_bad_frame(frames)
        raise MotionError(f"{name}: frame {bad} is not [human 15x3, robot 9x3] lists of numbers "
                          f"({why})")
    human, robot = human.astype(np.float64), robot.astype(np.float64)
    for label, arr, rows in (("human", human, NUM_JOINTS), ("robot", robot, NUM_ROBOT_POINTS)):
        if arr.ndim != 3 or arr.shape[1:] != (rows, 3):
            raise MotionError(f"{name}: {label} poses must be {rows}x3 per frame, got array shape "
                              f"{arr.shape} (frames, points, xyz)")
        if not np.all(np.isfinite(arr)):
            t, j = np.argwhere(~np.isfinite(arr))[0][:2]
            raise MotionError(f"{name}: non-finite {label} coordinate at frame {t}, point {j}")
    return human, robot


def _first_bad_frame(frames) -> tuple[int, str]:
    """Index of the first frame that does not hold a 15x3 and a 9x3 list of numbers, and what
    is wrong with it (error path only: a loop over frames)."""
    for i, f in enumerate(frames):
        try:
            if len(f) < 2:
                return i, f"{len(f)} entries instead of 2"
            for label, part, rows in (("human", f[0], NUM_JOINTS),
                                      ("robot", f[1], NUM_ROBOT_POINTS)):
                arr = np.array(part)
                if arr.dtype.kind not in "iuf":
                    odd = next((v for v in np.ravel(np.array(part, dtype=object))
                                if not isinstance(v, (int, float)) or isinstance(v, bool)), None)
                    return i, f"{label} holds {type(odd).__name__} {odd!r}"
                if arr.shape != (rows, 3):
                    return i, f"{label} has shape {arr.shape}, not ({rows}, 3)"
        except (TypeError, ValueError, KeyError, IndexError) as exc:
            return i, f"{type(exc).__name__}: {exc}"
    return -1, ""


def load_chico(path: str, placement: PlacementConfig = PlacementConfig()) -> Motion:
    """Load one CHICO recording (``ROOT/Sxx/action`` or a ``.pkl`` path) as a Motion in metres.

    The robot's 9 points are kept in ``Motion.robot_points``; both are placed together by
    ``placement`` (default ``"robot_base"``, see :mod:`hrc_env.motion.placement`).
    """
    file, subject, stem = _resolve(path)
    try:
        data = file.read_bytes()
    except OSError as exc:
        raise MotionError(f"cannot read CHICO file {str(file)!r}: {exc}") from None
    human_mm, robot_mm = _frames_to_arrays(safe_load_pickle(data, str(file)), str(file))
    human, robot = human_mm * MM, robot_mm * MM
    valid = np.ones(human.shape[:2], dtype=bool)
    place = compute_placement(placement, DEFAULT_PLACEMENT, PLACEMENTS, human, valid, robot)
    crash = stem.endswith(CRASH_SUFFIX)
    action = stem[: -len(CRASH_SUFFIX)] if crash else stem
    metadata = {
        "file": str(file),
        "dataset": "chico",
        "subject": subject,
        "crash": crash,
        "source_fps": CHICO_FPS,
        "source_units": "mm",
        "placement": place.as_dict(),
        "synthetic_joints": [],
        "gaps": None,
    }
    return Motion(place.apply(human), valid, CHICO_FPS, f"chico:{path}", action,
                  place.apply(robot), metadata)


def _load_spec(argument: str) -> Motion:
    path, options = split_options(argument, _OPTIONS)
    config = PlacementConfig()
    if "placement" in options:
        config = replace(config, mode=options["placement"])
    motion = load_chico(path, config)
    return replace(motion, source=f"chico:{argument}")


register_source("chico", _load_spec)
