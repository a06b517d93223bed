"""The forecaster commands, run for real with tiny budgets on procedural motion."""

from __future__ import annotations

import json

import pytest
import torch

from forecaster import checkpoint
from hrc_env.cli import main

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    pytest.importorskip("hrc_env.motion.procedural")
    out = tmp_path_factory.mktemp("cli")
    rc = main(["forecaster", "train", "--data", "procedural:hammer:0", "procedural:lift:1",
               "--val", "procedural:polish:2", "--out", str(out), "--teacher-epochs", "1",
               "--student-epochs", "1", "--stride", "25", "--no-progress",
               "--no-adjacency-decay", "teacher", "--distill", "0.5"])
    assert rc == 0
    return out


def test_train_options_reach_the_saved_config(trained):
    config = json.loads((trained / "config.json").read_text())
    assert config["teacher"]["decay_adjacency"] is False
    assert config["student"]["decay_adjacency"] is True
    assert config["distill"] == 0.5


def test_train_then_eval_writes_results_and_plot(trained, tmp_path, capsys):
    capsys.readouterr()
    out_json = tmp_path / "eval.json"
    rc = main(["forecaster", "eval", "--checkpoint", str(trained / "student.pt"), "--data",
               "procedural:polish:2", "procedural:place-hp:3", "--stride", "25", "--json",
               str(out_json)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "source: procedural" in printed and "zero_velocity" in printed
    rows = json.loads(out_json.read_text())["results"]
    models = {r["model"] for r in rows}
    assert {"zero_velocity", "const_velocity"} < models and len(models) == 3
    assert {r["clip"] for r in rows} >= {"polish:2", "place-hp:3", "ALL"}
    assert out_json.with_suffix(".png").stat().st_size > 1000


def test_bench_prints_latencies_of_every_path(trained, capsys):
    capsys.readouterr()
    assert main(["bench", "forecaster", "--checkpoint", str(trained / "student.pt"),
                 "--repeats", "3"]) == 0
    result = json.loads(capsys.readouterr().out)
    paths = ("eager_torch", "compiled", "onnxruntime", "numpy", "onnxruntime_network_only")
    assert set(result["latency_us"]) == {f"{p}_batch{b}" for p in paths for b in (1, 64)}
    assert set(result["speedup_vs_eager"]) == {f"{p}_batch{b}" for p in paths[1:] for b in (1, 64)}
    assert all(v > 0 for v in result["speedup_vs_eager"].values())
    assert max(result["max_abs_diff_m"].values()) < 1e-5


def test_bad_checkpoint_is_one_line_error(tmp_path, capsys):
    (tmp_path / "x.pt").write_bytes(b"junk")
    rc = main(["forecaster", "eval", "--checkpoint", str(tmp_path / "x.pt"), "--data",
               "procedural:hammer:0", "--stride", "50"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "is not a chico-hrc-forecaster checkpoint (malformed data: " in err
    assert "weights_only" not in err


@pytest.mark.parametrize("flag,value", [("--distill", "1.0"), ("--distill", "-0.1"),
                                        ("--no-adjacency-decay", "everything")])
def test_bad_training_options_are_refused(tmp_path, capsys, flag, value):
    with pytest.raises(SystemExit) as exc:
        main(["forecaster", "train", "--data", "procedural:hammer:0", "--out", str(tmp_path),
              flag, value])
    assert exc.value.code == 2
    assert flag in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing written


@pytest.mark.parametrize("share", ["0", "1.5", "half"])
def test_teacher_share_outside_0_1_is_refused(tmp_path, capsys, share):
    with pytest.raises(SystemExit) as exc:
        main(["forecaster", "train", "--data", "procedural:hammer:0", "--out", str(tmp_path),
              "--teacher-share", share])
    assert exc.value.code == 2
    assert "--teacher-share" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing written


def test_eval_can_add_a_fitted_linear_baseline(trained, tmp_path, capsys):
    pytest.importorskip("hrc_env.motion.procedural")
    out_json = tmp_path / "eval.json"
    rc = main(["forecaster", "eval", "--checkpoint", str(trained / "student.pt"), "--data",
               "procedural:polish:2", "--stride", "25", "--json", str(out_json),
               "--fit-linear", "procedural:hammer:0"])
    assert rc == 0
    rows = json.loads(out_json.read_text())["results"]
    linear = [r for r in rows if r["model"] == "linear" and r["clip"] == "ALL"]
    assert len(linear) == 1 and linear[0]["mpjpe_1000ms"] > 0
    capsys.readouterr()  # a validation-split clip cannot fit it
    rc = main(["forecaster", "eval", "--data", "procedural:polish:2", "--fit-linear",
               "vicon:/x/ObjectInspection/6.csv"])
    assert rc == 2
    assert "--fit-linear: no training-split clips" in capsys.readouterr().err


def test_dctmlp_trains_from_the_cli_and_evaluates_beside_the_student(trained, tmp_path, capsys):
    out = tmp_path / "mlp"
    rc = main(["forecaster", "train", "--arch", "dctmlp", "--hidden", "32", "--blocks", "1",
               "--dct-coefficients", "8", "--pose-weight", "0.5", "--data", "procedural:hammer:0",
               "--val",
               "procedural:polish:2", "--out", str(out), "--student-epochs", "1", "--stride",
               "25", "--no-progress"])
    assert rc == 0
    config = json.loads((out / "config.json").read_text())
    assert (config["arch"], config["mlp_hidden"], config["dct_coefficients"]) == ("dctmlp", 32, 8)
    assert config["mlp_pose_weight"] == 0.5
    assert checkpoint.load_net(out / "student.pt").config.pose_weight == 0.5
    assert config["student"]["lr"] == 1e-3  # the MLP's own default, not the graph nets' 0.1
    assert not (out / "teacher.pt").exists()
    capsys.readouterr()
    out_json = tmp_path / "eval.json"
    rc = main(["forecaster", "eval", "--checkpoint", str(trained / "student.pt"),
               str(out / "student.pt"), "--data", "procedural:polish:2", "--stride", "25",
               "--json", str(out_json)])
    assert rc == 0
    models = {r["model"] for r in json.loads(out_json.read_text())["results"]}
    assert models == {"sesgcn", "dctmlp", "zero_velocity", "const_velocity"}


def test_anchor_command_writes_an_anchored_copy(trained, tmp_path, capsys):
    out = tmp_path / "anchored.pt"
    assert main(["forecaster", "anchor", "--checkpoint", str(trained / "student.pt"),
                 "--seconds", "0.1", "--out", str(out)]) == 0
    assert json.loads(capsys.readouterr().out)["velocity_anchor_s"] == 0.1
    from forecaster.checkpoint import read

    assert read(out)["config"]["velocity_anchor_s"] == 0.1
    rc = main(["forecaster", "anchor", "--checkpoint", str(trained / "student.pt"),
               "--seconds", "0.1", "--out", str(out)])
    assert rc == 2 and "exists; pass --overwrite" in capsys.readouterr().err


def test_eval_through_a_sensor_scores_noisy_input_against_the_true_future(tmp_path, capsys):
    """``--sensor`` corrupts only the observed frames: zero velocity's error grows by about the
    noise, an all-zero sensor changes nothing, the draws repeat for a seed, and latency is
    refused before any clip loads."""
    pytest.importorskip("hrc_env.motion.procedural")

    def zero_velocity(*sensor, seed="0"):
        out = tmp_path / f"eval_{len(list(tmp_path.iterdir()))}.json"
        args = ["forecaster", "eval", "--data", "procedural:polish:2", "--stride", "10",
                "--json", str(out), "--plot", str(out.with_suffix(".png")), "--seed", seed]
        assert main(args + (["--sensor", *sensor] if sensor else [])) == 0
        rows = json.loads(out.read_text())["results"]
        return next(r["mpjpe_400ms"] for r in rows
                    if r["model"] == "zero_velocity" and r["clip"] == "ALL")

    exact = zero_velocity()
    assert zero_velocity("noise_m=0", "dropout=0") == exact
    noisy = zero_velocity("noise_m=0.05")
    assert noisy == zero_velocity("noise_m=0.05") != zero_velocity("noise_m=0.05", seed="1")
    assert noisy > exact + 20  # 5 cm per axis on the last observed pose
    capsys.readouterr()
    assert main(["forecaster", "eval", "--data", "procedural:polish:2", "--sensor",
                 "latency_s=0.08"]) == 2
    assert "latency_s" in capsys.readouterr().err
    assert main(["forecaster", "eval", "--data", "procedural:polish:2", "--sensor",
                 "noise=0.02"]) == 2
    assert "noise" in capsys.readouterr().err


def test_eval_takes_learnt_names_for_their_shipped_weights(tmp_path, capsys):
    """``--checkpoint sesgcn dctmlp`` evaluates the shipped weights, labelled by architecture, as
    the env's ``forecaster=`` names do (a name beside a file of its architecture is labelled
    ``shipped``); a baseline name is not a checkpoint and is refused."""
    pytest.importorskip("hrc_env.motion.procedural")
    from forecaster.registry import weights_path

    def labels(*checkpoints):
        out = tmp_path / "eval.json"
        assert main(["forecaster", "eval", "--checkpoint", *checkpoints, "--data",
                     "procedural:polish:2", "--stride", "25", "--json", str(out)]) == 0
        return {r["model"] for r in json.loads(out.read_text())["results"]}

    assert {"sesgcn", "dctmlp", "zero_velocity"} <= labels("sesgcn", "dctmlp")
    assert {"sesgcn:shipped", "sesgcn:assets"} <= labels("sesgcn", str(weights_path("sesgcn")))
    capsys.readouterr()
    assert main(["forecaster", "eval", "--checkpoint", "zero_velocity", "--data",
                 "procedural:polish:2"]) == 2
    assert "zero_velocity" in capsys.readouterr().err


def test_eval_through_a_lossy_sensor_puts_lost_frames_back_like_the_shield(tmp_path):
    """With ``--sensor dropout`` the windows' lost frames are put back and a stale window's
    forecast read ahead (the default, as the shield does): constant velocity's error falls
    against ``--lost-frames hold`` (it no longer reads a repeat as a stop), while zero
    velocity, which only reads the newest delivered frame, is the same either way."""
    pytest.importorskip("hrc_env.motion.procedural")
    import numpy as np

    from forecaster.augment import corrupt_windows
    from forecaster.cli import _through_sensor
    from forecaster.data import load_motions, make_windows
    from hrc_env.sensor import restore_lost

    def mpjpe(*extra):
        out = tmp_path / f"eval_{len(list(tmp_path.iterdir()))}.json"
        assert main(["forecaster", "eval", "--data", "procedural:hammer:2", "--stride", "5",
                     "--json", str(out), "--plot", str(out.with_suffix(".png")),
                     "--sensor", "dropout=0.3", *extra]) == 0
        rows = json.loads(out.read_text())["results"]
        return {r["model"]: r["mpjpe_1000ms"] for r in rows if r["clip"] == "ALL"}

    restored, held = mpjpe(), mpjpe("--lost-frames", "hold")
    assert restored["const_velocity"] < held["const_velocity"] - 5
    assert restored["zero_velocity"] == pytest.approx(held["zero_velocity"])
    windows = make_windows(load_motions(["procedural:hammer:2"]), stride=5)
    seen, stale = _through_sensor(windows, {"dropout": 0.3}, seed=0)
    raw, delivered = corrupt_windows(windows.past, np.random.default_rng(0), dropout=0.3,
                                     return_delivered=True)
    expected, k = restore_lost(raw, delivered)
    np.testing.assert_allclose(seen.past, expected)
    np.testing.assert_array_equal(stale, k)
    assert stale.max() > 0
    plain, none = _through_sensor(windows, {"dropout": 0.3}, seed=0, restore=False)
    np.testing.assert_allclose(plain.past, raw)
    assert none is None
