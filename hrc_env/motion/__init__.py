"""Operator motion: the :class:`Motion` type and the spec-string registry of its sources.

``load(spec)`` turns a spec into a Motion::

    load("procedural:hammer:3")                 # embedded generator, action and seed
    load("chico:/data/chico/S02/hammer")        # CHICO pickle (safe loader), mm -> m
    load("bvh:/data/cmu/62_07.bvh")             # CMU-style BVH, placed at the workbench
    load("vicon:/data/hra/CollaborativeHammering/0.csv")   # Vicon Tracker CSV export
    load("expmap:/data/cmu-mocap-expmap/walking/walking_1.txt")   # CMU-Mocap benchmark file

Each source module registers itself with :func:`register_source`. File sources take options
after ``?``, e.g. ``"chico:/data/chico/S02/hammer?placement=none"`` (see :func:`split_options`).
:func:`expand` turns a folder, a glob or a CHICO root into the specs of its files.
"""

from __future__ import annotations

import glob
import os
import re
from collections.abc import Callable
from importlib import import_module
from pathlib import Path

from hrc_env.errors import MotionError, choices
from hrc_env.motion.base import CHICO_FPS, Motion

__all__ = ["Motion", "CHICO_FPS", "expand", "load", "regular_file", "register_source", "sources",
           "split_options"]

Loader = Callable[[str], Motion]
_LOADERS: dict[str, Loader] = {}
# Source name -> module that registers it when imported (keeps `import hrc_env` light).
_SOURCE_MODULES = {
    "procedural": "hrc_env.motion.procedural",
    "chico": "hrc_env.motion.chico",
    "bvh": "hrc_env.motion.bvh",
    "vicon": "hrc_env.motion.vicon",
    "expmap": "hrc_env.motion.expmap",
}
#: File extension -> the source that reads it (used by :func:`expand`).
FILE_SOURCES = {".pkl": "chico", ".bvh": "bvh", ".csv": "vicon", ".txt": "expmap"}
#: Extensions other files share too: only names matching this count as motion files (the
#: CMU-Mocap benchmark's ``<action>_<n>.txt``, not a ``LICENSE.txt`` beside them; any name
#: loads with an explicit ``expmap:`` prefix).
FILE_NAMES = {".txt": re.compile(r"^[A-Za-z][A-Za-z_]*_\d+\.txt$")}
_GLOB_CHARS = frozenset("*?[")


def register_source(name: str, loader: Loader) -> None:
    """Make ``load(f"{name}:{argument}")`` call ``loader(argument)``."""
    _LOADERS[name] = loader


def sources() -> tuple[str, ...]:
    """Names of every known source."""
    return tuple(sorted(set(_SOURCE_MODULES) | set(_LOADERS)))


def load(spec: "str | Motion") -> Motion:
    """Load one operator motion from a spec string (``"source:argument"``) or pass a Motion."""
    if isinstance(spec, Motion):
        return spec
    if not isinstance(spec, str):
        raise MotionError(f"a motion spec must be a string or a Motion, got {type(spec).__name__}")
    name, sep, argument = spec.partition(":")
    if not sep:
        raise MotionError(
            f"motion spec {spec!r} has no source prefix; write 'SOURCE:ARGUMENT' with SOURCE one "
            f"of {choices(sources())}"
        )
    if name not in _LOADERS and name in _SOURCE_MODULES:
        import_module(_SOURCE_MODULES[name])
    if name not in _LOADERS:
        raise MotionError(
            f"unknown motion source {name!r} in {spec!r}; valid: {choices(sources())}"
        )
    motion = _LOADERS[name](argument)
    return motion


def split_options(argument: str, allowed: tuple[str, ...]) -> tuple[str, dict[str, str]]:
    """Split ``"PATH?key=value&key=value"`` into the path and its options.

    Raises:
        MotionError: an option is malformed or not one of ``allowed``.
    """
    path, sep, query = argument.partition("?")
    options: dict[str, str] = {}
    if sep:
        for item in query.split("&"):
            key, eq, value = item.partition("=")
            if not eq or not key:
                raise MotionError(f"malformed option {item!r} in {argument!r}; write key=value")
            if key not in allowed:
                raise MotionError(f"unknown option {key!r} in {argument!r}; valid: "
                                  f"{choices(allowed)}")
            options[key] = value
    return path, options


def regular_file(path: str | os.PathLike, what: str = "motion file") -> Path:
    """``path`` as a Path if it names a regular file (links followed); a named pipe, device or
    socket is refused from its ``stat`` alone, before anything opens it
    (:func:`hrc_env.files.regular_file`).

    Raises:
        MotionError: ``path`` does not exist, cannot be examined, or is not a regular file.
    """
    from hrc_env.files import regular_file as check

    return check(path, what, MotionError)


def _file_spec(path: str) -> str | None:
    suffix = Path(path).suffix.lower()
    source = FILE_SOURCES.get(suffix)
    if source is None or (suffix in FILE_NAMES and not FILE_NAMES[suffix].match(Path(path).name)):
        return None
    return f"{source}:{path}"


def _specs_in(paths, source: str | None = None) -> list[str]:
    """Specs of the files among ``paths`` (folders searched recursively), sorted, de-duplicated."""
    found: set[str] = set()
    for path in paths:
        files = (
            [os.path.join(d, f) for d, _, names in os.walk(path) for f in names]
            if os.path.isdir(path) else [path]
        )
        for f in files:
            spec = _file_spec(f)
            if spec is not None and (source is None or spec.startswith(source + ":")):
                found.add(spec)
    return sorted(found)


def _expand_spec(name: str, argument: str, spec: str) -> list[str]:
    """A spec whose argument may be a folder or a glob: its files' specs, options kept."""
    path, qsep, query = argument.partition("?")
    if not (os.path.isdir(path) or _GLOB_CHARS & set(path)):
        return [spec]
    # CHICO's layout form names files without their extension.
    pattern = path + ".pkl" if name == "chico" and not os.path.isdir(path) else path
    suffix = f"?{query}" if qsep else ""
    specs = [s + suffix for s in _specs_in(glob.glob(pattern, recursive=True), name)]
    if not specs:
        raise MotionError(f"no {name} files match {spec!r}")
    return specs


def expand(spec_or_dir: str) -> list[str]:
    """Turn a spec, file, folder or glob into a sorted list of single-motion specs.

    * ``"procedural:hammer:3"`` or any spec naming one motion: returned as it is;
    * a folder (a CHICO root, a folder of ``.bvh``/``.csv`` such as ``shared/motion``): every
      ``.pkl`` (CHICO), ``.bvh``, ``.csv`` (Vicon) and ``<action>_<n>.txt`` (expmap) file below
      it, recursively;
    * a file: its spec by extension (``.pkl`` -> ``chico:``, ``.bvh``, ``.csv`` -> ``vicon:``,
      ``.txt`` -> ``expmap:``);
    * a glob (``"data/**/*.bvh"``), also after a source prefix (``"chico:ROOT/S0*/hammer"``).

    Raises:
        MotionError: nothing matches, or a file has an extension no source reads.
    """
    if not isinstance(spec_or_dir, str) or not spec_or_dir:
        raise MotionError(f"expected a spec, file, folder or glob, got {spec_or_dir!r}")
    name, sep, argument = spec_or_dir.partition(":")
    if sep and name in sources():
        return _expand_spec(name, argument, spec_or_dir)
    if os.path.exists(spec_or_dir) and not os.path.isdir(spec_or_dir):
        regular_file(spec_or_dir)  # a pipe or device: refused here, never opened
    if os.path.isfile(spec_or_dir):
        spec = _file_spec(spec_or_dir)
        if spec is None:
            raise MotionError(f"no source reads {spec_or_dir!r}; known extensions: "
                              f"{choices(FILE_SOURCES)} (.txt: <action>_<n>.txt benchmark "
                              f"names; other names: write 'expmap:PATH')")
        return [spec]
    if not (os.path.isdir(spec_or_dir) or _GLOB_CHARS & set(spec_or_dir)):
        raise MotionError(
            f"{spec_or_dir!r} is neither an existing file or folder, a glob, nor a spec "
            f"'SOURCE:ARGUMENT' with SOURCE one of {choices(sources())}"
        )
    specs = _specs_in(glob.glob(spec_or_dir, recursive=True))
    if not specs:
        raise MotionError(f"no motion files ({choices(FILE_SOURCES)}) in {spec_or_dir!r}")
    return specs
