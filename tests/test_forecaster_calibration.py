"""Split-conformal forecast margins: quantiles, coverage, margins, files, shipped files, CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from forecaster import calibration as C
from forecaster.baselines import ZeroVelocity
from forecaster.data import ClipInfo, Windows

REPO = Path(__file__).resolve().parents[1]
ASSETS = REPO / "assets"
SHIPPED = ("sesgcn", "sts", "zero_velocity", "const_velocity")


# -- quantiles and coverage --------------------------------------------------------------------

def test_radius_is_the_documented_order_statistic():
    rng = np.random.default_rng(0)
    for n, alpha, rank in ((19, 0.1, 18), (9, 0.1, 9), (99, 0.05, 95), (10, 0.5, 6)):
        assert C.conformal_rank(n, alpha) == rank == math.ceil((n + 1) * (1 - alpha) - 1e-9)
        values = rng.permutation(np.arange(1.0, n + 1))  # the k-th smallest is k
        assert C.conformal_radii(values[:, None], [alpha])[0, 0] == rank


def test_too_few_windows_refuses_an_infinite_radius():
    with pytest.raises(C.CalibrationError, match="too few calibration windows.*at least 9"):
        C.conformal_radii(np.ones((8, 3)), [0.1])
    C.conformal_radii(np.ones((9, 3)), [0.1])  # 9 is enough


def test_valid_mask_sets_each_columns_n():
    scores = np.arange(1.0, 21.0)[:, None].repeat(2, axis=1)
    valid = np.ones_like(scores, bool)
    valid[10:, 1] = False  # column 1 has n = 10 -> rank 10 at alpha 0.1
    r = C.conformal_radii(scores, [0.1], valid)[0]
    assert r.tolist() == [19.0, 10.0]


def test_exchangeable_coverage_is_at_least_one_minus_alpha():
    """Calibrate on n scores, test on an (n+1)-th from the same law, many independent trials:
    the coverage is rank/(n+1) exactly in expectation (19/21 here), where the plain empirical
    quantile (the 18th of 20) covers 18/21 < 0.9."""
    rng = np.random.default_rng(1)
    n, trials, alpha = 20, 40000, 0.1
    draws = rng.exponential(size=(n + 1, trials))
    radius = C.conformal_radii(draws[:n], [alpha])[0]
    covered = (draws[n] <= radius).mean()
    assert covered >= 1 - alpha - 0.006
    assert abs(covered - 19 / 21) < 0.006
    naive = np.sort(draws[:n], axis=0)[int(np.ceil(n * (1 - alpha))) - 1]  # 18th of 20
    assert (draws[n] <= naive).mean() < 1 - alpha - 0.02


def _correlated_groups(rng, n):
    """(n, 2, T) scores of two groups that err together only in part."""
    base = rng.exponential(size=(n, 1, 4))
    own = rng.exponential(size=(n, 2, 4))
    return base + own * np.array([1.0, 0.5])[None, :, None]


def test_joint_radii_cover_every_group_at_once():
    rng = np.random.default_rng(2)
    cal, test = _correlated_groups(rng, 4000), _correlated_groups(rng, 40000)
    valid = np.ones(cal.shape, bool)
    joint = C.joint_radii(cal, valid, [0.1])[0]  # (G, T)
    marginal = C.conformal_radii(cal, [0.1], valid)[0]
    whole_joint = (test <= joint[None]).all(axis=1).mean()
    whole_marginal = (test <= marginal[None]).all(axis=1).mean()
    assert abs(whole_joint - 0.9) < 0.015
    assert whole_marginal < 0.88  # each group at 90 % covers both less often
    assert (joint >= marginal).all()
    one = cal[:, :1]  # a single group: exactly the plain conformal quantile
    np.testing.assert_array_equal(C.joint_radii(one, valid[:, :1], [0.1]),
                                  C.conformal_radii(one, [0.1]))


def test_group_scores_take_the_largest_error_of_recorded_joints():
    true = np.zeros((1, 2, 15, 3))
    pred = np.zeros_like(true)
    pred[0, :, 11, 0] = 0.5  # wrist off by 0.5 m
    pred[0, :, 3, 0] = 2.0  # ankle off by 2 m, but not recorded
    mask = np.ones((1, 2, 15), bool)
    mask[0, :, 1:7] = False  # legs missing (Vicon)
    groups = {"arms": C.ARMS, "body": C.BODY, "legs": (1, 2, 3, 4, 5, 6)}
    scores, valid = C.group_scores(pred, true, mask, groups)
    assert scores.shape == (1, 3, 2)
    np.testing.assert_allclose(scores[0, 0], 0.5)
    np.testing.assert_allclose(scores[0, 1], 0.0)
    assert valid[0, :2].all() and not valid[0, 2].any()


# -- the Calibration object --------------------------------------------------------------------

def _calibration(horizon=25, alphas=(0.05, 0.1)):
    radii = np.empty((len(alphas), 2, horizon))
    radii[:, 0] = 2.0  # arms
    radii[:, 1] = 1.0  # body
    factor = np.arange(len(alphas), 0, -1, dtype=float)  # smaller alpha, larger radius
    radii *= np.arange(1, horizon + 1)[None, None] * factor[:, None, None]
    return C.Calibration(alphas, horizon, 0.04, {"arms": C.ARMS, "body": C.BODY}, radii, 100,
                         ("procedural:hammer:1000000001",), "test")


def test_margins_map_groups_to_joints_and_limbs():
    from hrc_env.skeleton import LIMB_NAMES

    cal = _calibration()
    m = cal.margins(0.1)
    assert m.shape == (25, 15)
    np.testing.assert_allclose(m[:, 11], 2.0 * np.arange(1, 26))
    np.testing.assert_allclose(m[:, 0], 1.0 * np.arange(1, 26))
    np.testing.assert_allclose(cal.margins(0.05), 2 * m)
    limbs = cal.limb_margins(0.1)
    assert limbs.shape == (25, len(LIMB_NAMES)) == (25, 17)
    frame = dict(zip(LIMB_NAMES, limbs[0], strict=True))
    assert frame["r_forearm"] == frame["l_forearm"] == 2.0
    assert frame["r_upper_arm"] == 2.0  # shoulder (body) to elbow (arms): the larger
    assert frame["torso"] == frame["head"] == frame["r_thigh"] == frame["neck"] == 1.0


def test_head_limb_depends_on_nose_and_neck():
    dep = C.limb_joint_dependence()
    from hrc_env.skeleton import LIMB_NAMES

    head = LIMB_NAMES.index("head")
    assert set(np.flatnonzero(dep[head])) == {7, 8}
    m = np.zeros((1, 15))
    m[0, 8] = 0.3  # only the neck is uncertain: the head sphere's centre moves with it
    assert C.joint_to_limb_margins(m)[0, head] == 0.3


def test_unknown_alpha_lists_the_valid_ones():
    cal = _calibration()
    with pytest.raises(C.CalibrationError, match=r"0\.2.*valid: 0\.05, 0\.1"):
        cal.margins(0.2)
    cal.margins(0.1 + 1e-12)  # within tolerance


def test_default_margins_grow_linearly():
    m = C.default_margins(25, 0.04)
    assert m.shape == (25, 15)
    t = 0.04 * np.arange(1, 26)
    np.testing.assert_allclose(m[:, 4], 0.15 + 0.5 * t)
    assert m[24, 0] == pytest.approx(C.DEFAULT_MARGIN_M) and C.DEFAULT_MARGIN_AT_S == 1.0
    assert C.default_limb_margins(25, 0.04).shape == (25, 17)


# -- files -------------------------------------------------------------------------------------

def test_save_load_round_trip_and_no_silent_overwrite(tmp_path):
    cal = _calibration()
    path = cal.save(tmp_path / "c.json")
    back = C.load(path, horizon=25)
    assert back == cal and back != _calibration(alphas=(0.3,))
    assert back.alphas == cal.alphas and back.groups == cal.groups
    np.testing.assert_allclose(back.radii_m, cal.radii_m)
    assert back.sources == cal.sources and back.forecaster == "test"
    before = path.read_text()
    other = _calibration(alphas=(0.3,))
    with pytest.raises(C.CalibrationError, match="exists"):
        other.save(path)
    assert path.read_text() == before
    other.save(path, overwrite=True)
    assert C.load(path).alphas == (0.3,)
    assert [p.name for p in tmp_path.iterdir()] == ["c.json"]  # no temp file left


def _write(tmp_path, edit):
    data = _calibration().to_json()
    edit(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    return path


def _set(key, value):
    return lambda d: d.__setitem__(key, value)


def _radius(value):
    def edit(d):
        d["radii_m"][1][0][3] = value
    return edit


BAD = {
    "missing alphas": (lambda d: d.pop("alphas"), "alphas"),
    "missing radii": (lambda d: d.pop("radii_m"), "radii_m"),
    "missing horizon": (lambda d: d.pop("horizon"), "horizon"),
    "missing groups": (lambda d: d.pop("groups"), "groups"),
    "negative radius": (_radius(-0.1), "radii_m"),
    "NaN radius": (_radius(float("nan")), "radii_m"),
    "infinite radius": (_radius(float("inf")), "radii_m"),
    "wrong shape": (lambda d: [g.pop() for a in d["radii_m"] for g in a], "radii_m"),
    "ragged radii": (lambda d: d["radii_m"][0][0].pop(), "radii_m"),
    "unknown joint": (lambda d: d["groups"][0]["joints"].append(15), "groups"),
    "joint in no group": (lambda d: d["groups"][1]["joints"].remove(0), "groups"),
    "alpha of 1": (_set("alphas", [0.05, 1.0]), "alphas"),
    "alpha of 0": (_set("alphas", [0.0, 0.1]), "alphas"),
    "unsorted alphas": (_set("alphas", [0.1, 0.05]), "alphas"),
    "horizon not an int": (_set("horizon", "25"), "horizon"),
    "dt negative": (_set("dt", -0.04), "dt"),
    "bad checkpoint hash": (_set("checkpoint_sha256", "abc"), "checkpoint_sha256"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_files_name_the_file_and_field(tmp_path, case):
    edit, fieldname = BAD[case]
    path = _write(tmp_path, edit)
    with pytest.raises(C.CalibrationError) as info:
        C.load(path)
    assert str(path) in str(info.value) and repr(fieldname) in str(info.value)


def test_wrong_horizon_missing_and_malformed_files(tmp_path):
    path = _calibration(horizon=20).save(tmp_path / "h20.json")
    with pytest.raises(C.CalibrationError, match=r"h20\.json.*'horizon' is 20.*25 frames"):
        C.load(path, horizon=25)
    with pytest.raises(C.CalibrationError, match=r"nope\.json.*no such file"):
        C.load(tmp_path / "nope.json")
    broken = tmp_path / "broken.json"
    broken.write_text('{"alphas": [0.1], "horizon": ')
    with pytest.raises(C.CalibrationError, match=r"broken\.json.*malformed JSON"):
        C.load(broken)
    top = tmp_path / "list.json"
    top.write_text("[1, 2]")
    with pytest.raises(C.CalibrationError, match=r"list\.json.*JSON object"):
        C.load(top)


def test_calibration_for_checkpoint_paths_and_names(tmp_path, monkeypatch):
    ckpt = tmp_path / "run" / "student.pt"
    assert C.calibration_for(ckpt) is None
    _calibration().save(tmp_path / "run" / "student.calibration.json")
    assert C.calibration_for(str(ckpt), horizon=25).n_windows == 100
    assert C.calibration_for("oracle") is None
    for name in SHIPPED:
        assert C.calibration_path(name).name == C.SHIPPED_FILES[name]
    monkeypatch.setattr(C, "_assets_dir", lambda: ASSETS)
    assert C.calibration_for("sesgcn", horizon=25).forecaster == "sesgcn_student.pt"


# -- shipped files -----------------------------------------------------------------------------

@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_files_load_with_horizon_25_and_no_test_data(name):
    cal = C.load(ASSETS / C.SHIPPED_FILES[name], horizon=25, dt=0.04)
    assert 0.1 in cal.alphas and cal.n_windows > 10000
    assert {C.data_role(s) for s in cal.sources} == {"val"}
    assert {s.partition(":")[0] for s in cal.sources} == {"vicon", "bvh", "procedural"}
    r = cal.margins(0.1)
    assert r.shape == (25, 15) and r[24].min() > r[9].max() > r[0].max() > 0
    # a smaller alpha never gives a smaller radius
    assert (np.diff(cal.radii_m, axis=0) <= 1e-12).all()


@pytest.mark.parametrize("name, weights", [("sesgcn", "sesgcn_student.pt"),
                                           ("sts", "sts_gcn.pt"), ("dctmlp", "dctmlp.pt"),
                                           ("dctmlp_gated", "dctmlp_gated_noisy.pt")])
def test_shipped_files_match_the_shipped_weights(name, weights):
    cal = C.load(ASSETS / C.SHIPPED_FILES[name])
    assert cal.forecaster == (name if name == "dctmlp_gated" else weights)
    assert cal.checkpoint_sha256 == C.file_sha256(ASSETS / weights)


def test_dctmlp_gated_ships_its_noisy_view_margins_calibrated_through_a_camera():
    """The shield's margins for the windows the gate sends to the noisy-view net: that net's
    own file beside its weights, calibrated through the modelled camera (without latency)."""
    cal = C.load(ASSETS / "dctmlp_gated_noisy.calibration.json", horizon=25, dt=0.04)
    assert cal.checkpoint_sha256 == C.file_sha256(ASSETS / "dctmlp_gated_noisy.pt")
    assert cal.clearance_sensor == {"noise_m": 0.02, "dropout": 0.05, "offset_m": 0.03}
    assert {C.data_role(s) for s in cal.sources} == {"val"}
    exact = C.load(ASSETS / C.SHIPPED_FILES["dctmlp"], horizon=25, dt=0.04)
    assert (cal.clearance_margins(0.07) > exact.clearance_margins(0.07)).all()


def test_dctmlp_gated_ships_the_dctmlp_margins():
    """On the calibration clips (exact motion capture) the gate sends every window to the
    DCT-MLP, so the gated forecaster's margins are the DCT-MLP's."""
    gated = C.load(ASSETS / C.SHIPPED_FILES["dctmlp_gated"])
    dctmlp = C.load(ASSETS / C.SHIPPED_FILES["dctmlp"])
    np.testing.assert_array_equal(gated.radii_m, dctmlp.radii_m)
    assert gated.sources == dctmlp.sources


def test_default_margin_bounds_zero_velocity_radii():
    zv = C.load(ASSETS / C.SHIPPED_FILES["zero_velocity"])
    assert (C.default_margins(25, 0.04) >= zv.margins(0.1) - 1e-9).all()


# -- calibrate() on synthetic windows ----------------------------------------------------------

def _windows(rng, n, clips=4):
    """Windows whose zero-velocity error is random (exchangeable across windows)."""
    past = np.zeros((n, 10, 15, 3))
    future = rng.normal(scale=0.05, size=(n, 25, 15, 3)).cumsum(axis=1)
    mask = np.ones((n, 25, 15), bool)
    clip = np.arange(n) % clips
    infos = tuple(ClipInfo(f"{'vicon' if c % 2 else 'bvh'}:clip{c}.csv",
                           "vicon" if c % 2 else "bvh", "") for c in range(clips))
    return Windows(past, future, mask, clip, infos)


class _Counting(ZeroVelocity):
    def __init__(self):
        super().__init__()
        self.batches = []

    def predict(self, past):
        self.batches.append(len(past))
        return super().predict(past)


def test_calibrate_is_batched_and_covers_fresh_windows():
    rng = np.random.default_rng(3)
    model = _Counting()
    cal = C.calibrate(model, _windows(rng, 3000), alphas=(0.1, 0.2), groups="arms_body",
                      chunk=1024, forecaster_name="zv")
    assert model.batches == [1024, 1024, 952]
    assert cal.radii_m.shape == (2, 2, 25) and cal.n_windows == 3000
    report = C.coverage(cal, ZeroVelocity(), _windows(rng, 6000))
    cov = np.array(report["sources"]["ALL"]["per_alpha"]["0.1"]["covered"])
    assert cov.shape == (25,) and abs(cov.mean() - 0.9) < 0.02
    assert set(report["sources"]) == {"bvh", "vicon", "ALL"}
    assert report["sources"]["vicon"]["windows"] == 3000


def test_leave_one_clip_out_reports_each_held_out_source():
    rng = np.random.default_rng(4)
    report = C.leave_one_clip_out(ZeroVelocity(), _windows(rng, 2000), alphas=(0.1,),
                                  groups="all")
    assert report["method"] == "leave-one-clip-out"
    cov = np.array(report["sources"]["ALL"]["per_alpha"]["0.1"]["covered"])
    assert abs(cov.mean() - 0.9) < 0.03


def test_calibrate_refuses_test_split_and_training_clips():
    with pytest.raises(C.CalibrationError, match="test-split"):
        C.check_roles(["procedural:hammer:1600000000"])
    with pytest.raises(C.CalibrationError, match="training-split"):
        C.check_roles(["procedural:hammer:0"])
    C.check_roles(["procedural:hammer:0"], allow_train=True)
    C.check_roles(["procedural:hammer:1200000000"])
    assert C.data_role("vicon:x/PickPlaceCloseHuman/0.csv") == "val"


def test_operator_specs_follow_the_seed_split():
    from agents.wrappers import SEED_SPLITS, split_motion

    specs = C.split_operators("operators:validation:3:2")
    assert specs == [split_motion("validation", i) for i in (2, 3, 4)]
    low, high = SEED_SPLITS["validation"]
    assert all(low <= int(s.rpartition(":")[2]) < high for s in specs)
    with pytest.raises(C.CalibrationError, match="operators:SPLIT:N"):
        C.split_operators("operators:validation")


# -- command line ------------------------------------------------------------------------------

def test_cli_calibrate_then_coverage_round_trip(tmp_path, capsys):
    pytest.importorskip("hrc_env.motion.procedural")
    from hrc_env.cli import main

    out = tmp_path / "zv.calibration.json"
    data = ["--data", "operators:validation:2", "--source-stride", "procedural=20"]
    rc = main(["forecaster", "calibrate", "--checkpoint", "zero_velocity", *data,
               "--alpha", "0.1", "0.3", "--out", str(out), "--no-progress"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    cal = C.load(out, horizon=25)
    assert cal.alphas == (0.1, 0.3) and cal.n_windows == summary["windows"] > 50
    assert all(C.data_role(s) == "val" for s in cal.sources)
    rc = main(["forecaster", "calibrate", "--checkpoint", "zero_velocity", *data,
               "--alpha", "0.2", "--out", str(out), "--no-progress"])
    assert rc == 2 and "exists" in capsys.readouterr().err
    assert C.load(out).alphas == (0.1, 0.3)  # kept
    report_path = tmp_path / "cov.json"
    rc = main(["eval", "coverage", "--calibration", str(out), "--checkpoint", "zero_velocity",
               *data, "--json", str(report_path), "--no-progress"])
    assert rc == 0
    text = capsys.readouterr()
    assert "in-sample" in text.err and "1000 ms" in text.out
    report = json.loads(report_path.read_text())
    cell = report["sources"]["procedural"]["per_alpha"]["0.1"]
    assert cell["target"] == 0.9 and len(cell["covered"]) == 25
    assert min(cell["covered"]) >= 0.9  # in-sample: at least rank / n


def test_cli_refuses_test_data_and_names_without_out(tmp_path, capsys):
    pytest.importorskip("hrc_env.motion.procedural")
    from hrc_env.cli import main

    rc = main(["forecaster", "calibrate", "--checkpoint", "zero_velocity", "--data",
               "operators:test:1", "--out", str(tmp_path / "x.json"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "1 test-split clip" in err and "no validation-split clips" in err
    rc = main(["forecaster", "calibrate", "--checkpoint", "zero_velocity", "--data",
               "operators:validation:1", "--no-progress"])
    assert rc == 2 and "--out FILE.json is needed" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_cli_checkpoint_writes_its_calibration_beside_it(tmp_path, capsys):
    pytest.importorskip("hrc_env.motion.procedural")
    import shutil

    from hrc_env.cli import main

    ckpt = tmp_path / "sts.pt"
    shutil.copy(ASSETS / "sts_gcn.pt", ckpt)
    rc = main(["forecaster", "calibrate", "--checkpoint", str(ckpt), "--data",
               "operators:validation:1", "--source-stride", "procedural=40", "--alpha", "0.5",
               "--no-progress"])
    assert rc == 0
    assert json.loads(capsys.readouterr().out)["out"] == str(tmp_path / "sts.calibration.json")
    cal = C.calibration_for(ckpt, horizon=25)
    assert cal.forecaster == "sts.pt" and cal.alphas == (0.5,)
    assert cal.checkpoint_sha256 == C.file_sha256(ckpt)
    ckpt.write_bytes(ckpt.read_bytes() + b"retrained")  # the checkpoint changes afterwards
    with pytest.raises(C.CalibrationError, match=r"sts\.calibration\.json.*'checkpoint_sha256'"):
        C.calibration_for(ckpt)


def test_calibrate_refuses_non_finite_forecasts():
    class Broken(ZeroVelocity):
        def predict(self, past):
            out = super().predict(past)
            out[3, 5, 2, 0] = np.nan
            return out

    with pytest.raises(C.CalibrationError, match="NaN or infinite poses for 1 of 200"):
        C.calibrate(Broken(), _windows(np.random.default_rng(5), 200), forecaster_name="b")
