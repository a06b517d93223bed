"""Safety-vs-throughput curves: a small real sweep, CSV contents, re-plotting, CLI errors."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from agents.curves import (
    CurveConfig,
    _env_for,
    plot_curves,
    points,
    run_curves,
    summarise,
    tasks,
    with_turn_taking,
)
from agents.wrappers import SEED_SPLITS
from hrc_env.cli import main
from hrc_env.errors import ConfigError

torch.set_num_threads(1)


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("curves")
    cfg = CurveConfig(out=str(out), episodes=2, seconds=2.0, progress=False,
                      controllers=("full_speed", "fixed_speed:0.3",
                                   "forecast_yield:0.13,0.3,forecaster=const_velocity"))
    run_curves(cfg)
    return out


def test_sweep_writes_episodes_curves_and_plot(sweep_dir):
    episodes = _rows(sweep_dir / "episodes.csv")
    assert len(episodes) == 3 * 2
    for row in episodes:
        low, high = SEED_SPLITS["test"]
        assert low <= int(row["motion"].rsplit(":", 1)[1]) < high  # held-out operators
        assert float(row["duration_s"]) == pytest.approx(2.0)
        assert float(row["collisions_per_hour"]) == pytest.approx(
            int(row["collisions"]) / (2.0 / 3600))
    # every point sees the same operators in the same order
    by_point = {}
    for row in episodes:
        by_point.setdefault(row["point"], []).append(row["motion"])
    assert len({tuple(v) for v in by_point.values()}) == 1
    curves = _rows(sweep_dir / "curves.csv")
    assert [c["curve"] for c in curves] == ["full_speed", "fixed_speed", "forecast_yield"]
    for c in curves:
        assert float(c["throughput_cpm_low"]) <= float(c["throughput_cpm"]) \
            <= float(c["throughput_cpm_high"])
    assert any(c["pareto"] == "True" for c in curves)
    assert (sweep_dir / "curves.png").stat().st_size > 10_000
    assert (sweep_dir / "curves_moving_collisions_per_hour.png").is_file()
    for row in episodes:
        assert int(row["moving_collisions"]) <= int(row["collisions"])


def test_summary_recomputed_from_episodes_and_replot(sweep_dir):
    before = (sweep_dir / "curves.csv").read_text()
    (sweep_dir / "curves.png").unlink()
    summary = summarise(sweep_dir)
    assert (sweep_dir / "curves.csv").read_text() == before  # a pure function of episodes.csv
    ep = _rows(sweep_dir / "episodes.csv")
    full = [float(r["throughput_cpm"]) for r in ep if r["point"] == "full_speed"]
    assert summary[0]["throughput_cpm"] == pytest.approx(np.mean(full))
    assert plot_curves(sweep_dir).is_file()


def test_points_and_tasks():
    cfg = CurveConfig(out="x", episodes=3, controllers=("fixed_speed", "ssm:0.3"),
                      policies=("runs/a",), motions=("procedural:lift:7",))
    pts = points(cfg)
    assert [c for c, _ in pts] == ["fixed_speed"] * 4 + ["ssm", "ppo"]
    assert pts[-1] == ("ppo", "ppo:path=runs/a")
    todo = tasks(cfg)
    assert len(todo) == len(pts) * 4 and todo[3].motion == "procedural:lift:7"
    fc = CurveConfig(out="x", controllers=("forecast_yield",), forecaster="oracle")
    assert all("forecaster=oracle" in p for _, p in points(fc))
    # validation-split operators are other operators than the test split's
    val = CurveConfig(out="x", episodes=3, controllers=("full_speed",), split="validation")
    test = CurveConfig(out="x", episodes=3, controllers=("full_speed",))
    seeds = [{int(t.motion.rsplit(":", 1)[1]) for t in tasks(c)} for c in (val, test)]
    assert all(1_000_000_000 <= s < 1_500_000_000 for s in seeds[0])
    assert all(s >= 1_500_000_000 for s in seeds[1])
    ckpt = CurveConfig(out="x", controllers=("forecast_yield",), forecaster="runs/x/student.pt")
    assert all("forecaster=runs/x/student.pt" in p for _, p in points(ckpt))


def test_turn_taking_reaches_every_episode_env():
    cfg = CurveConfig(out="x", episodes=2, controllers=("full_speed",), turn_taking="scripted")
    assert {t.turn_taking for t in tasks(cfg)} == {"scripted"}
    _, env = _env_for("full_speed", 2.0, "scripted")
    assert env.unwrapped.config.operator.turn_taking == "scripted"
    _, env = _env_for("full_speed", 2.0)
    assert env.unwrapped.config.operator.turn_taking == "reactive"
    kwargs = with_turn_taking({"operator": {"max_wait": 3.0}, "safety": "ssm"}, "scripted")
    assert kwargs["operator"]["max_wait"] == 3.0 and kwargs["safety"] == "ssm"
    assert kwargs["operator"]["turn_taking"] == "scripted"
    with pytest.raises(ConfigError, match="turn_taking"):
        CurveConfig(out="x", turn_taking="polite")


def test_the_sensor_reaches_every_episode_env_and_bad_fields_are_refused(tmp_path, capsys):
    cfg = CurveConfig(out="x", episodes=2, controllers=("full_speed",),
                      sensor=(("latency_s", 0.08), ("noise_m", 0.01)))
    assert {t.sensor for t in tasks(cfg)} == {(("latency_s", 0.08), ("noise_m", 0.01))}
    _, env = _env_for("full_speed", 2.0, "reactive", tasks(cfg)[0].sensor)
    assert env.unwrapped.sensor.lag == 2 and env.unwrapped.config.sensor.noise_m == 0.01
    _, env = _env_for("full_speed", 2.0)
    assert env.unwrapped.sensor.exact
    with pytest.raises(ConfigError, match="unknown SensorConfig field.*'lag'"):
        CurveConfig(out="x", sensor=(("lag", 2.0),))
    with pytest.raises(ConfigError, match="SensorConfig.dropout"):
        CurveConfig(out="x", sensor=(("dropout", 1.5),))
    out = tmp_path / "curves"
    assert main(["eval", "curves", "--out", str(out), "--controllers", "full_speed",
                 "--sensor", "latency_s"]) == 2
    assert "--sensor wants FIELD=VALUE" in capsys.readouterr().err
    assert not (out / "episodes.csv").exists()


def test_bad_curve_configs():
    with pytest.raises(ConfigError, match="unknown controller 'nope'"):
        points(CurveConfig(out="x", controllers=("nope",)))
    with pytest.raises(ConfigError):
        CurveConfig(out="x", episodes=0)
    with pytest.raises(ConfigError):
        CurveConfig(out="x", seconds=float("nan"))
    with pytest.raises(ConfigError, match="split must be 'validation' or 'test'"):
        CurveConfig(out="x", split="train")
    with pytest.raises(ConfigError, match="unknown forecaster 'psychic'"):
        points(CurveConfig(out="x", controllers=("forecast_yield",), forecaster="psychic"))
    with pytest.raises(ConfigError, match="does not exist"):
        summarise("/nonexistent/dir")


def test_parallel_workers_match_serial(tmp_path, sweep_dir):
    cfg = CurveConfig(out=str(tmp_path), episodes=2, seconds=2.0, workers=2, progress=False,
                      controllers=("full_speed",))
    run_curves(cfg)
    serial = [r for r in _rows(sweep_dir / "episodes.csv") if r["point"] == "full_speed"]
    parallel = _rows(tmp_path / "episodes.csv")
    for a, b in zip(serial, parallel):
        assert (a["motion"], a["collisions"], a["min_separation_m"]) == \
            (b["motion"], b["collisions"], b["min_separation_m"])


def test_cli_unknown_controller_exits_with_a_clear_error(tmp_path, capsys):
    code = main(["eval", "curves", "--out", str(tmp_path), "--controllers", "full_speed,bogus"])
    assert code == 2
    err = capsys.readouterr().err
    assert "unknown controller 'bogus'" in err and "'forecast_yield'" in err


def test_cli_bad_policy_folder_fails_before_any_episode(tmp_path, capsys):
    out = tmp_path / "c"
    code = main(["eval", "curves", "--out", str(out), "--controllers", "full_speed",
                 "--policy", str(tmp_path / "missing"), "--episodes", "1"])
    assert code == 2 and "does not exist" in capsys.readouterr().err
    assert not (out / "episodes.csv").exists()


def test_cli_replot(sweep_dir, capsys):
    assert main(["eval", "curves", "--out", str(sweep_dir), "--replot"]) == 0
    printed = capsys.readouterr().out.split()
    assert printed[0].endswith("curves.png")
    assert printed[1].endswith("curves_moving_collisions_per_hour.png")


def test_parked_robot_collisions_are_not_moving_collisions():
    """An operator who walks into a parked robot collides, but the robot did not move."""
    from agents.curves import EpisodeTask, run_episode

    task = EpisodeTask("fixed_speed", "fixed_speed:speed=0.0", "procedural:span_heavy:2", 0, 2.0)
    parked = run_episode(task)
    assert parked.collisions >= 1 and parked.moving_collisions == 0
    moving = run_episode(EpisodeTask("full_speed", "full_speed", "procedural:span_heavy:2", 0, 2.0))
    assert moving.moving_collisions >= 1  # the hand meets the tool as it starts off


def test_pfl_violations_are_a_safety_axis(sweep_dir):
    episodes = _rows(sweep_dir / "episodes.csv")
    for row in episodes:
        assert int(row["pfl_robot_violations"]) <= int(row["collisions"])
        assert int(row["pfl_violations"]) <= int(row["collisions"])
        assert float(row["pfl_violations_per_hour"]) == pytest.approx(
            int(row["pfl_violations"]) / (float(row["duration_s"]) / 3600))
    curves = _rows(sweep_dir / "curves.csv")
    assert all("pfl_violations_per_hour_low" in c and "pareto_pfl_violations" in c
               for c in curves)
    assert (sweep_dir / "curves_pfl_violations_per_hour.png").is_file()


def test_episodes_written_before_the_pfl_columns_still_summarise(sweep_dir, tmp_path):
    rows = _rows(sweep_dir / "episodes.csv")
    old = [k for k in rows[0] if not k.startswith("pfl_")]
    with open(tmp_path / "episodes.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=old)
        writer.writeheader()
        writer.writerows({k: r[k] for k in old} for r in rows)
    summary = summarise(tmp_path)
    assert "pfl_violations_per_hour" not in summary[0] and "pareto" in summary[0]
    assert plot_curves(tmp_path, "moving_collisions_per_hour").is_file()
    with pytest.raises(ConfigError, match="no 'pfl_violations_per_hour' column"):
        plot_curves(tmp_path, "pfl_violations_per_hour")
