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


# ---------------------------------------------------------------------- CLI: errors, --out
def test_a_closed_stdout_pipe_is_a_quiet_exit_1():
    """``chico-hrc data inspect ... | head -1``: the reader is gone before the output is."""
    import subprocess
    import sys

    code = "import sys; from hrc_env.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.Popen([sys.executable, "-c", code, "data", "inspect",
                             "procedural:hammer:0"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.close()  # like head exiting: every write to the pipe now fails
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, err.decode()
    assert b"Traceback" not in err and b"BrokenPipe" not in err and b"Exception" not in err


def test_an_os_error_is_one_line_with_status_1(monkeypatch, capsys):
    import hrc_env.motion.cli as motion_cli

    def denied(args):
        raise PermissionError(13, "Permission denied", "/data/S02/hammer.pkl")

    monkeypatch.setattr(motion_cli, "inspect_command", denied)
    assert main(["data", "inspect", "anything"]) == 1
    err = capsys.readouterr().err
    assert err == "chico-hrc: error: /data/S02/hammer.pkl: Permission denied\n"


def _no_work(monkeypatch):
    """Make the expensive part of each command fail the test if it is ever reached."""
    import agents.curves
    import agents.demo
    import agents.ppo
    import forecaster.train

    def reached(*args, **kwargs):
        raise AssertionError("the command started working before checking --out")

    for module, name in ((agents.demo, "run_demo"), (agents.ppo, "train"),
                         (agents.curves, "run_curves"), (forecaster.train, "train_from_specs")):
        monkeypatch.setattr(module, name, reached)


COMMANDS = {
    "demo": ["demo"],
    "train ppo": ["train", "ppo"],
    "eval curves": ["eval", "curves"],
    "forecaster train": ["forecaster", "train", "--data", "procedural:hammer:0"],
}


@pytest.mark.parametrize("command", list(COMMANDS))
def test_out_naming_a_file_is_a_clear_error(command, tmp_path, monkeypatch, capsys):
    _no_work(monkeypatch)
    file = tmp_path / "results.txt"
    file.write_text("keep me")
    assert main([*COMMANDS[command], "--out", str(file)]) == 2
    err = capsys.readouterr().err
    assert "is an existing file; it must name a folder" in err and err.count("\n") == 1
    assert file.read_text() == "keep me"


@pytest.mark.parametrize("command", list(COMMANDS))
def test_unwritable_out_fails_before_any_work(command, tmp_path, monkeypatch, capsys):
    _no_work(monkeypatch)
    (tmp_path / "file").write_text("")
    out = tmp_path / "file" / "run"  # below a file: cannot be created, even by root
    assert main([*COMMANDS[command], "--out", str(out)]) == 2
    assert "is not a writable folder (Not a directory)" in capsys.readouterr().err


def test_a_read_only_out_folder_is_refused(tmp_path, monkeypatch, capsys):
    from hrc_env.cli import output_dir
    from hrc_env.errors import ConfigError

    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o500)
    try:
        if os.access(out, os.W_OK):  # root ignores permissions
            pytest.skip("running with permission to write anywhere")
        with pytest.raises(ConfigError, match="not a writable folder"):
            output_dir(str(out))
    finally:
        out.chmod(0o700)


@pytest.mark.parametrize("content", [b"", b"garbage, not a checkpoint"])
def test_forecaster_resume_checks_last_pt_before_writing(content, tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "last.pt").write_bytes(content)
    (out / "config.json").write_text("ORIGINAL")
    code = main(["forecaster", "train", "--data", "procedural:hammer:0", "--val",
                 "procedural:hammer:1", "--out", str(out), "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert "last.pt" in err and err.count("\n") == 1
    assert "weights_only" not in err
    assert ("is an empty file" if not content else "(refused by the safe unpickler") in err
    assert (out / "config.json").read_text() == "ORIGINAL"
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "last.pt"]


def test_forecaster_resume_refuses_a_checkpoint_that_is_no_training_state(tmp_path, capsys):
    import shutil

    from forecaster.pretrained import shipped_path

    out = tmp_path / "run"
    out.mkdir()
    shutil.copy(shipped_path(), out / "last.pt")  # a model, not a training state
    code = main(["forecaster", "train", "--data", "procedural:hammer:0", "--val",
                 "procedural:hammer:1", "--out", str(out), "--no-progress"])
    assert code == 2
    assert "not a training state" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["last.pt"]


# ---------------------------------------------------------------------- messages
class _Payload:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_broken_checkpoints_say_why_without_torch_advice(tmp_path):
    import pickle

    import torch

    empty, garbage, hostile = tmp_path / "empty.pt", tmp_path / "garbage.pt", tmp_path / "h.pt"
    empty.write_bytes(b"")
    garbage.write_bytes(b"\x80\x02 not a checkpoint at all")
    marker = tmp_path / "ran"
    torch.save({"format": "chico-hrc-forecaster", "payload": _Payload(marker)}, hostile)
    truncated = tmp_path / "truncated.pt"
    from forecaster.pretrained import shipped_path

    truncated.write_bytes(shipped_path().read_bytes()[:4096])
    messages = {}
    for path in (empty, garbage, hostile, truncated):
        with pytest.raises(ForecasterError) as info:
            forecaster.load(str(path))
        messages[path.name] = str(info.value)
    assert messages["empty.pt"] == f"checkpoint {str(empty)!r} is an empty file"
    for name in ("garbage.pt", "h.pt", "truncated.pt"):
        message = messages[name]
        assert "is not a chico-hrc-forecaster checkpoint (" in message, message
        assert "weights_only" not in message and "trusted source" not in message, message
        assert message.rstrip(")").rsplit("(", 1)[1].strip(), message  # a non-empty reason
    assert "refused by the safe unpickler" in messages["h.pt"]
    assert not marker.exists()
    pickle.loads(pickle.dumps(_Payload(marker)))
    assert marker.exists()  # the payload was live
