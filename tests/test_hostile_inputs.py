"""Inputs a careful user might try that must not hang, crash or mislead: named pipes among the
files a loader reads, unwritable or mistyped ``--out`` folders, broken pipes on stdout, bad
checkpoints for ``--resume``, and the messages of broken checkpoint and CHICO files."""

from __future__ import annotations

import os
import threading

import pytest

import forecaster
from forecaster.errors import ForecasterError
from hrc_env.cli import main
from hrc_env.errors import MotionError
from hrc_env.motion import expand, load
from hrc_env.motion.inspect import inspect_path

pytestmark = pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs named pipes")


def _finishes(fn, fifos, timeout: float = 20.0):
    """Run ``fn`` in a thread; fail (and unblock a reader by opening ``fifos`` for writing)
    if it is still running after ``timeout`` seconds. Returns ``fn``'s result or exception."""
    box: dict = {}

    def run():
        try:
            box["result"] = fn()
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            box["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(timeout)
    if thread.is_alive():
        for fifo in fifos:  # a reader blocked in open() continues once a writer appears
            try:
                os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
            except OSError:
                pass
        thread.join(5)
        pytest.fail(f"{getattr(fn, '__name__', fn)} blocked on a named pipe")
    return box.get("error", box.get("result"))


@pytest.fixture
def pipes(tmp_path):
    """A folder whose motion files are all named pipes (one per file source)."""
    (tmp_path / "S02").mkdir()
    paths = [tmp_path / "walk.bvh", tmp_path / "0.csv", tmp_path / "S02" / "hammer.pkl"]
    for path in paths:
        os.mkfifo(path)
    return tmp_path, paths


@pytest.mark.parametrize("spec", ["bvh:{0}/walk.bvh", "vicon:{0}/0.csv",
                                  "chico:{0}/S02/hammer.pkl", "chico:{0}/S02/hammer"])
def test_load_refuses_a_named_pipe_without_opening_it(pipes, spec):
    root, paths = pipes
    error = _finishes(lambda: load(spec.format(root)), paths)
    assert isinstance(error, MotionError), error
    assert "named pipe, not a regular file" in str(error)


def test_expand_and_inspect_refuse_pipes(pipes):
    root, paths = pipes
    error = _finishes(lambda: expand(str(paths[0])), paths)
    assert isinstance(error, MotionError) and "named pipe" in str(error)
    result = _finishes(lambda: inspect_path(str(root)), paths)
    assert not result.ok and len(result.errors) == 3
    assert all("named pipe" in message for _, message in result.errors)


def test_data_inspect_command_reports_pipes(pipes, capsys):
    root, paths = pipes
    code = _finishes(lambda: main(["data", "inspect", str(root)]), paths)
    assert code == 1
    out = capsys.readouterr().out
    assert out.count("named pipe") == 3 and "3 errors" in out


def test_forecaster_checkpoint_refuses_a_pipe(tmp_path):
    fifo = tmp_path / "student.pt"
    os.mkfifo(fifo)
    error = _finishes(lambda: forecaster.load(str(fifo)), [fifo])
    assert isinstance(error, ForecasterError), error
    assert "not a regular file" in str(error)
