"""Sweeps that survive interruptions and failures, and run on Ray: episodes.csv written as
episodes finish, re-runs that resume, failed episodes reported with the rest kept, ``--ray``
addresses refused fast, and Ray runs (a local instance started here) equal to local ones."""

from __future__ import annotations

import csv
import io
import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
import torch
import yaml

from agents.curves import CurveConfig, run_curves
from agents.distributed import JobsFailed
from hrc_env.cli import main
from hrc_env.errors import ConfigError

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[1]
#: Four short episodes: two points, two test-split operators each.
SWEEP = dict(episodes=2, seconds=2.0, progress=False,
             controllers=("full_speed", "fixed_speed:0.3"))
SWEEP_ARGS = ["--controllers", "full_speed,fixed_speed:0.3", "--episodes", "2",
              "--seconds", "2", "--no-progress"]
#: Timing, not a result: the one column that differs between two runs of the same episodes.
TIMING = "sim_steps_per_s"


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _results(path):
    return [{k: v for k, v in r.items() if k != TIMING} for r in _rows(path)]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The sweep run once, uninterrupted, in this process."""
    out = tmp_path_factory.mktemp("reference")
    run_curves(CurveConfig(out=str(out), **SWEEP))
    return out / "episodes.csv"


@pytest.fixture
def bad_clip(tmp_path):
    """A recorded clip that exists (the sweep accepts it) but is no Vicon export: its episode
    fails when the env loads it."""
    path = tmp_path / "broken.csv"
    path.write_text("not,a,vicon,export\n")
    return path


def test_an_interrupted_sweep_keeps_its_episodes_and_resumes(tmp_path, reference):
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": "egl"}
    proc = subprocess.Popen([sys.executable, "-m", "hrc_env.cli", "eval", "curves", "--out",
                             str(out), *SWEEP_ARGS], env=env, stderr=subprocess.PIPE, text=True)
    path = out / "episodes.csv"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if path.is_file() and len(path.read_text().splitlines()) >= 2:  # header + 1 episode
            proc.send_signal(signal.SIGINT)
            break
        time.sleep(0.02)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode != 0, "no episode reached episodes.csv before the sweep ended"
    assert proc.returncode == 130 and "run the same command again to resume" in err
    kept = _rows(path)
    assert 1 <= len(kept) < 4  # flushed as they finished, not written at the end
    assert not (out / "curves.csv").exists()
    with open(path, "a") as fh:  # and a row torn by a kill in mid-write
        fh.write("full_speed,full_speed,procedural:pol")
    assert main(["eval", "curves", "--out", str(out), *SWEEP_ARGS]) == 0
    final = _rows(path)
    assert _results(path) == _results(reference)  # the same file as one uninterrupted run
    by_key = {(r["point"], r["motion"]): r for r in final}
    for row in kept:  # the finished episodes were kept, not played again (their timing too)
        assert by_key[(row["point"], row["motion"])] == row
    assert (out / "curves.csv").is_file()
    before = path.read_text()  # a finished sweep run again plays nothing and changes nothing
    assert main(["eval", "curves", "--out", str(out), *SWEEP_ARGS]) == 0
    assert path.read_text() == before


def test_a_resume_must_be_the_same_sweep(tmp_path, reference):
    out = tmp_path / "run"
    out.mkdir()
    (out / "episodes.csv").write_bytes(reference.read_bytes())
    (out / "curves_config.json").write_bytes(
        (reference.parent / "curves_config.json").read_bytes())
    before = (out / "episodes.csv").read_bytes()
    with pytest.raises(ConfigError, match=r"different sweep \(episodes: 2 there, 3 now\)"):
        run_curves(CurveConfig(out=str(out), **{**SWEEP, "episodes": 3}))
    with pytest.raises(ConfigError, match="seconds: 2.0 there, 3.0 now"):
        run_curves(CurveConfig(out=str(out), **{**SWEEP, "seconds": 3.0}))
    with pytest.raises(ConfigError, match="turn_taking: 'reactive' there, 'scripted' now"):
        run_curves(CurveConfig(out=str(out), **{**SWEEP, "turn_taking": "scripted"}))
    # a sweep stored before reactive operators existed was played with scripted ones
    old = json.loads((out / "curves_config.json").read_text())
    del old["turn_taking"]
    (out / "curves_config.json").write_text(json.dumps(old))
    with pytest.raises(ConfigError, match="turn_taking: 'scripted' there, 'reactive' now"):
        run_curves(CurveConfig(out=str(out), **SWEEP))
    (out / "curves_config.json").write_bytes(
        (reference.parent / "curves_config.json").read_bytes())
    assert (out / "episodes.csv").read_bytes() == before  # never overwritten
    # how it runs is not what it measures: other workers or Ray may resume it
    done = run_curves(CurveConfig(out=str(out), **{**SWEEP, "workers": 2}))
    assert (done / "episodes.csv").read_bytes() == before
    text = before.decode().replace("min_separation_m", "min_gap_m")
    (out / "episodes.csv").write_text(text)
    with pytest.raises(ConfigError, match="has columns"):
        run_curves(CurveConfig(out=str(out), **SWEEP))
    (out / "curves_config.json").unlink()
    with pytest.raises(ConfigError, match="cannot check it is the same sweep"):
        run_curves(CurveConfig(out=str(out), **SWEEP))


def test_a_failed_episode_is_reported_and_the_rest_kept(tmp_path, bad_clip, capsys):
    out = tmp_path / "run"
    args = ["eval", "curves", "--out", str(out), "--controllers", "full_speed", "--episodes",
            "1", "--seconds", "2", "--no-progress", "--motion", str(bad_clip)]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "1 of 2 episodes failed" in err and f"full_speed on vicon:{bad_clip}" in err
    assert "expected 5 header lines" in err  # the episode's own error
    rows = _rows(out / "episodes.csv")
    assert [r["motion"].split(":")[0] for r in rows] == ["procedural"]
    before = (out / "episodes.csv").read_bytes()
    assert main(args) == 1  # a re-run retries only the failed episode
    assert "1 of 2 episodes failed" in capsys.readouterr().err
    assert (out / "episodes.csv").read_bytes() == before


@pytest.mark.parametrize("address, message", [
    ("127.0.0.1:1", "no Ray cluster reachable at 127.0.0.1:1"),
    ("10.0.0.5", "expected 'auto', 'local', HOST:PORT"),
    ("ray://host:99999", "expected 'auto', 'local', HOST:PORT"),
])
def test_an_unreachable_or_malformed_ray_address_fails_fast(tmp_path, capsys, address,
                                                            message):
    out = tmp_path / "never"
    t0 = time.monotonic()
    code = main(["eval", "curves", "--out", str(out), *SWEEP_ARGS, "--ray", address])
    assert time.monotonic() - t0 < 10
    assert code == 2 and message in capsys.readouterr().err
    assert not (out / "episodes.csv").exists()
    t0 = time.monotonic()
    code = main(["train", "ppo", "--out", str(tmp_path / "t"), "--seeds", "0,1", "--ray",
                 address, "--timesteps", "64"])
    assert time.monotonic() - t0 < 10
    assert code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "t" / "seed_0").exists()


def test_ray_missing_is_a_clear_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    code = main(["eval", "curves", "--out", str(tmp_path), *SWEEP_ARGS, "--ray", "local"])
    assert code == 2 and "pip install 'chico-hrc[ray]'" in capsys.readouterr().err


def test_the_package_imports_without_ray():
    """Ray is an optional extra: no module imports it at load time."""
    code = ("import sys; sys.modules['ray'] = None\n"
            "import agents.cli, agents.curves, agents.seeds, agents.distributed, hrc_env.cli\n"
            "from hrc_env.cli import build_parser; build_parser()")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]


def test_bad_seed_lists(tmp_path, capsys):
    for seeds in ("0,x", "1,1", ""):
        assert main(["train", "ppo", "--out", str(tmp_path), "--seeds", seeds]) == 2
        assert "--seeds must" in capsys.readouterr().err


# ---------------------------------------------------------------------------------- Ray
@pytest.fixture(scope="module")
def ray_instance():
    """One local Ray instance for the module (start-up takes seconds)."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": str(REPO), "MUJOCO_GL": "egl"}})
    yield ray
    ray.shutdown()


def test_ray_episodes_equal_the_local_ones(tmp_path, reference, ray_instance):
    out = tmp_path / "ray"
    run_curves(CurveConfig(out=str(out), ray="auto", **SWEEP))
    assert _results(out / "episodes.csv") == _results(reference)
    assert (out / "curves.csv").is_file()


def test_a_failed_ray_task_is_retried_then_reported(tmp_path, bad_clip, ray_instance):
    cfg = CurveConfig(out=str(tmp_path), ray="auto", retries=1, controllers=("full_speed",),
                      episodes=1, seconds=2.0, progress=False, motions=(str(bad_clip),))
    with pytest.raises(JobsFailed, match=r"1 of 2 episodes failed after 1 retries") as exc:
        run_curves(cfg)
    assert "MotionError" in str(exc.value) and "expected 5 header lines" in str(exc.value)
    rows = _rows(tmp_path / "episodes.csv")
    assert len(rows) == 1 and rows[0]["motion"].startswith("procedural:")


def _tiny_train_config(tmp_path, out):
    from agents.ppo import TrainConfig, default_hyperparams_path

    data = yaml.safe_load(default_hyperparams_path().read_text())
    data["CHICO-HRC-v0"].update(n_steps=64, batch_size=64, n_epochs=1,
                                policy_kwargs={"net_arch": [16, 16]})
    hp = tmp_path / "ppo.yml"
    hp.write_text(yaml.safe_dump(data))
    return TrainConfig(out=str(out), timesteps=128, n_envs=1, config=str(hp), episode_steps=32,
                       forecaster="const_velocity", eval_freq=0, checkpoint_freq=64,
                       progress_bar=False)


def _weights(run: Path) -> dict:
    with zipfile.ZipFile(run / "model.zip") as zf:
        return torch.load(io.BytesIO(zf.read("policy.pth")), weights_only=True)


def test_seeds_train_on_ray_as_they_do_locally(tmp_path, ray_instance):
    from agents.seeds import train_seeds

    ray_runs = train_seeds(_tiny_train_config(tmp_path, tmp_path / "ray"), (0, 1), ray="auto")
    assert [r.seed for r in ray_runs] == [0, 1] and all(r.error is None for r in ray_runs)
    local_cfg = _tiny_train_config(tmp_path, tmp_path / "local")
    (local,) = train_seeds(local_cfg, (1,))
    assert local.out == tmp_path / "local" / "seed_1" and local.result.timesteps == 128
    a, b, other = _weights(ray_runs[1].out), _weights(local.out), _weights(ray_runs[0].out)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], other[k]) for k in a)  # the seed reached the run
    from dataclasses import replace

    (again,) = train_seeds(replace(local_cfg, resume=True), (1,))  # finished: not retrained
    assert again.skipped and again.result.timesteps == 128


def test_ray_map_retries_a_task_that_failed_and_reports_one_that_keeps_failing(tmp_path,
                                                                              ray_instance):
    """A task that fails on its first attempt and succeeds on its retry gives its result; one
    that fails every attempt is reported with its error, after its retries, and the others
    still finish."""
    from agents.distributed import ray_map

    marks = tmp_path / "attempts"
    marks.mkdir()

    def flaky(job):  # defined here, so Ray ships it by value
        import uuid

        (marks / f"{job}-{uuid.uuid4().hex}").touch()
        if job == "always" or len(list(marks.glob(f"{job}-*"))) == 1:
            raise RuntimeError(f"attempt of {job} failed")
        return job.upper()

    outcomes = {o.job: o for o in ray_map(flaky, ["once", "always"], retries=1)}
    assert outcomes["once"].ok and outcomes["once"].result == "ONCE"
    assert not outcomes["always"].ok and "attempt of always failed" in outcomes["always"].error
    assert len(list(marks.glob("once-*"))) == 2 and len(list(marks.glob("always-*"))) == 2
