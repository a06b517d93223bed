"""The declared dependencies are the ones the code needs: each is imported by the package or
named here with the library that loads it, and what ``train ppo``'s progress bar needs is
declared (a plain ``pip install chico-hrc`` must run every command)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hrc_env", "forecaster", "agents")
#: Distribution name -> import name, where they differ.
IMPORT_NAMES = {"pyyaml": "yaml", "pillow": "PIL", "mujoco-menagerie": "mujoco_menagerie",
                "stable-baselines3": "stable_baselines3", "imageio-ffmpeg": "imageio_ffmpeg",
                "dm-control": "dm_control"}
#: Dependencies no module imports itself, and the library that needs them at run time.
LOADED_BY_OTHERS = {
    "rich": "stable-baselines3's progress bar (train ppo), with tqdm",
    "imageio-ffmpeg": "imageio's mp4 writer (demo videos)",
    "tensorboard": "stable-baselines3's 'tensorboard' log format (train ppo)",
}


def _dependencies() -> list[str]:
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return [re.split(r"[<>=!~ ;\[]", d, maxsplit=1)[0].lower()
            for d in data["project"]["dependencies"]]


def _optional_dependencies() -> list[str]:
    """Distribution names of the optional extras (``pip install chico-hrc[EXTRA]``)."""
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return [re.split(r"[<>=!~ ;\[]", d, maxsplit=1)[0].lower()
            for deps in data["project"].get("optional-dependencies", {}).values() for d in deps]


def _import_names(node) -> set[str]:
    if isinstance(node, ast.Import):
        return {a.name.split(".")[0] for a in node.names}
    if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
        return {node.module.split(".")[0]}
    return set()


def _imported_modules() -> set[str]:
    found: set[str] = set()
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                found |= _import_names(node)
    return found


def test_every_dependency_is_used():
    imported = _imported_modules()
    unused = [d for d in _dependencies()
              if IMPORT_NAMES.get(d, d.replace("-", "_")) not in imported
              and d not in LOADED_BY_OTHERS]
    assert not unused, f"declared but never imported: {unused}"


def test_imported_third_party_modules_are_declared():
    import sys

    declared = {IMPORT_NAMES.get(d, d.replace("-", "_"))
                for d in _dependencies() + _optional_dependencies()}
    local = set(PACKAGES) | set(sys.stdlib_module_names) | {"__future__"}
    undeclared = sorted(_imported_modules() - local - declared)
    assert not undeclared, f"imported but not declared: {undeclared}"


def test_optional_extras_are_imported_only_where_used():
    """A module of an optional extra (ray) is imported inside the functions that need it,
    never when a package module loads, so the default install imports everything."""
    core = {IMPORT_NAMES.get(d, d.replace("-", "_")) for d in _dependencies()}
    optional = {IMPORT_NAMES.get(d, d.replace("-", "_")) for d in _optional_dependencies()}
    assert "ray" in optional
    eager = []
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            tree = ast.parse(path.read_text(), str(path))
            for node in tree.body:  # module level, including under if/try at module level
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    continue  # their imports run when called
                for sub in ast.walk(node):
                    eager += [f"{path.relative_to(ROOT)}: {m}"
                              for m in _import_names(sub) & (optional - core)]
    assert not eager, f"optional extras imported at module level: {eager}"


def test_the_progress_bar_of_train_ppo_has_its_dependencies():
    deps = _dependencies()
    assert "rich" in deps and "tqdm" in deps
    from stable_baselines3.common.callbacks import ProgressBarCallback

    ProgressBarCallback()  # raises ImportError when rich or tqdm is missing


def test_dm_control_is_not_declared_unused():
    """dm-control's IK moves the redundant joints off the task's waypoints (the full-speed cycle
    changes by 0.03 s), so the project's own solver stays and dm-control is not declared."""
    assert "dm-control" not in _dependencies() or "dm_control" in _imported_modules()
