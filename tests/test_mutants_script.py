"""``scripts/mutants.py`` stays in step with the code: each mutant's text is found exactly once
in its file (a stale mutant would check nothing), its replacement differs, and its tests exist."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_mutant_applies_to_the_current_code():
    spec = importlib.util.spec_from_file_location("mutants", ROOT / "scripts" / "mutants.py")
    mutants = importlib.util.module_from_spec(spec)
    sys.modules["mutants"] = mutants  # dataclasses look their module up there
    try:
        spec.loader.exec_module(mutants)
    finally:
        del sys.modules["mutants"]
    assert len(mutants.MUTANTS) >= 30
    for m in mutants.MUTANTS:
        assert (ROOT / m.path).read_text().count(m.old) == 1, (m.path, m.what)
        assert m.new != m.old, m.what
        assert all((ROOT / t).is_file() for t in m.tests.split()), m.what
