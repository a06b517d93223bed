"""The procedural operator: valid, deterministic, varied and physically plausible clips."""

from __future__ import annotations

import hashlib
from dataclasses import replace

import numpy as np
import pytest

from hrc_env.errors import ConfigError, MotionError
from hrc_env.motion import load
from hrc_env.motion.procedural import ACTIONS, ProceduralConfig, generate
from hrc_env.skeleton import EDGES, JOINT_INDEX, bone_lengths
from hrc_env.workcell import DEFAULT_WORKCELL

J = JOINT_INDEX
WRISTS = [J["r_wrist"], J["l_wrist"]]
SEEDS = (0, 1, 2)
UP = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def clips() -> dict[tuple[str, int], object]:
    """Every action by a few operators, generated once for the whole module."""
    return {(a, s): generate(a, s) for a in ACTIONS for s in SEEDS}


def wrist_speeds(motion) -> np.ndarray:
    """(T-1, 2) wrist speeds in m/s."""
    w = motion.positions[:, WRISTS]
    return np.linalg.norm(np.diff(w, axis=0), axis=-1) * motion.fps


def horizontal(v: np.ndarray) -> np.ndarray:
    v = v * np.array([1.0, 1.0, 0.0])
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.mark.parametrize("action", ACTIONS)
def test_every_action_makes_a_valid_minute(clips, action):
    m = clips[(action, 0)]
    assert m.positions.shape == (1500, 15, 3)
    assert m.valid.all() and np.isfinite(m.positions).all()
    assert m.fps == 25.0 and m.action == action and m.source == f"procedural:{action}:0"
    assert m.metadata["seed"] == 0
    assert 1.55 <= m.metadata["anthropometry"]["stature"] <= 1.90


def test_spec_strings_load_the_same_clip():
    a = load("procedural:hammer:3")
    np.testing.assert_array_equal(a.positions, generate("hammer", 3).positions)
    np.testing.assert_array_equal(load("procedural:lift").positions, generate("lift", 0).positions)
    assert a.source == "procedural:hammer:3"


def test_deterministic_per_seed_and_varied_across_seeds(clips):
    for action in ACTIONS:
        again = generate(action, 1)
        np.testing.assert_array_equal(again.positions, clips[(action, 1)].positions)
        a, b = clips[(action, 0)].positions, clips[(action, 1)].positions
        assert np.abs(a - b).mean() > 0.02, action
    statures = {clips[("polish", s)].metadata["anthropometry"]["stature"] for s in SEEDS}
    assert len(statures) == len(SEEDS)
    places = np.array([clips[("polish", s)].metadata["operator_position"] for s in SEEDS])
    spread = np.linalg.norm(places - DEFAULT_WORKCELL.operator_position, axis=1)
    assert spread.max() <= 0.03 + 1e-9 and spread.max() > 0.0
    tempos = {clips[("polish", s)].metadata["tempo"] for s in SEEDS}
    assert len(tempos) == len(SEEDS)


def test_a_seed_is_one_person_in_every_action(clips):
    ref = clips[(ACTIONS[0], 2)].metadata["anthropometry"]
    for action in ACTIONS[1:]:
        assert clips[(action, 2)].metadata["anthropometry"] == ref


def test_bone_lengths_are_constant_and_human(clips):
    for (action, seed), m in clips.items():
        lengths = bone_lengths(m.positions)
        assert lengths.std(axis=0).max() < 1e-9, (action, seed)
        stature = m.metadata["anthropometry"]["stature"]
        idx = {edge: i for i, edge in enumerate(EDGES)}
        thigh = lengths[0, idx[(1, 2)]] / stature
        forearm = lengths[0, idx[(10, 11)]] / stature
        assert 0.21 < thigh < 0.28 and 0.12 < forearm < 0.17


@pytest.mark.parametrize("action", ACTIONS)
def test_wrist_speeds_match_recorded_operators(clips, action):
    """Recorded wrist speeds (shared/motion/README.md): p50 0.21-0.25, p99 1.6-2.2, max ~3 m/s
    over all clips; per task p50 0.14-0.46 m/s; hammering peaks about 1.9 m/s."""
    v = np.concatenate([wrist_speeds(clips[(action, s)]).ravel() for s in SEEDS])
    p50, p99, vmax = np.percentile(v, 50), np.percentile(v, 99), v.max()
    assert 0.05 < p50 < 0.5, p50
    assert 0.9 < p99 < 2.3, p99
    assert vmax < 3.0, vmax
    if action == "hammer":
        assert 1.3 < vmax < 2.4


def test_feet_stay_planted_with_knees_forward(clips):
    for (action, seed), m in clips.items():
        p = m.positions
        ankles = p[:, [J["r_ankle"], J["l_ankle"]]]
        assert np.abs(ankles - ankles[0]).max() < 1e-6, (action, seed)
        assert np.all((ankles[..., 2] > 0.05) & (ankles[..., 2] < 0.09))
        hips = p[:, [J["r_hip"], J["l_hip"]]]
        knees = p[:, [J["r_knee"], J["l_knee"]]]
        axis = (ankles - hips) / np.linalg.norm(ankles - hips, axis=-1, keepdims=True)
        rel = knees - hips
        off = rel - np.sum(rel * axis, axis=-1, keepdims=True) * axis
        facing = horizontal(np.cross(p[:, J["l_hip"]] - p[:, J["r_hip"]], UP))
        assert np.all(np.sum(off * facing[:, None], axis=-1) > 0), (action, seed)


def test_head_above_neck_above_pelvis(clips):
    for m in clips.values():
        z = m.positions[..., 2]
        assert np.all(z[:, J["nose"]] > z[:, J["neck"]])
        assert np.all(z[:, J["neck"]] > z[:, J["pelvis"]] + 0.15)
        assert np.all(z[:, J["pelvis"]] > 0.7)


def test_elbows_bend_down_and_out(clips):
    """The elbow leaves the shoulder-wrist line downward/outward, never up and in."""
    for (action, seed), m in clips.items():
        p = m.positions
        lateral = horizontal(p[:, J["r_shoulder"]] - p[:, J["l_shoulder"]])  # to the right
        for s, e, w, out in ((9, 10, 11, lateral), (12, 13, 14, -lateral)):
            axis = p[:, w] - p[:, s]
            axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
            rel = p[:, e] - p[:, s]
            off = rel - np.sum(rel * axis, axis=-1, keepdims=True) * axis
            bent = np.linalg.norm(off, axis=-1) > 0.02
            assert bent.mean() > 0.5, (action, seed)
            assert np.all(np.sum(off * (out - UP), axis=-1)[bent] > 0), (action, seed)


def test_wrists_never_sink_into_the_bench(clips):
    cell = DEFAULT_WORKCELL
    hx, hy = cell.table_size[0] / 2 - 0.08, cell.table_size[1] / 2 - 0.08
    for m in clips.values():
        w = m.positions[:, WRISTS].reshape(-1, 3)
        over = (np.abs(w[:, 0]) < hx) & (np.abs(w[:, 1]) < hy)
        assert over.any()
        assert w[over, 2].min() > cell.table_height + 0.02


@pytest.mark.parametrize("action", ACTIONS)
def test_hands_go_where_the_robot_works(clips, action):
    cell = DEFAULT_WORKCELL
    bay = np.array([*cell.bay_position, cell.table_height])
    base = np.array(cell.robot_base)
    for s in SEEDS:
        w = clips[(action, s)].positions[:, WRISTS]
        assert np.linalg.norm(w - bay, axis=-1).min() < 0.3
        near_robot = np.linalg.norm(w - base, axis=-1).min(axis=1) < 0.8
        assert near_robot.mean() > 0.3, (action, s)


def test_hands_stay_out_of_the_robot_base(clips):
    """Targets keep 18 cm from the base axis; paths between them and sway may cut in a little."""
    base = np.array(DEFAULT_WORKCELL.robot_base)
    for m in clips.values():
        w = m.positions[:, WRISTS].reshape(-1, 3)
        low = w[:, 2] < base[2] + 0.25
        assert np.linalg.norm(w[low, :2] - base[:2], axis=-1).min() > 0.11


def test_workspace_reach_fraction_brings_hands_closer_to_the_robot():
    base = np.array(DEFAULT_WORKCELL.robot_base)

    def closeness(fraction: float) -> float:
        cfg = ProceduralConfig(duration=30.0, workspace_reach_fraction=fraction)
        d = [np.linalg.norm(generate("place-lp", s, cfg).positions[:, WRISTS] - base, axis=-1)
             for s in SEEDS]
        return float(np.mean([np.mean(x.min(axis=1) < 0.35) for x in d]))

    assert closeness(1.0) > closeness(0.0) + 0.05


def test_lift_reaches_the_shelf(clips):
    shelf = DEFAULT_WORKCELL.shelf_height
    for s in SEEDS:
        m = clips[("lift", s)]
        top = m.positions[:, J["r_wrist"], 2].max()
        stature = m.metadata["anthropometry"]["stature"]
        assert top > shelf - (0.15 if stature < 1.65 else 0.05)
    assert all(clips[(a, 0)].positions[:, WRISTS, 2].max() < 1.5 for a in ACTIONS if a != "lift")


def trunk_yaw(m) -> np.ndarray:
    """Angle (rad) between the shoulder line's facing and the operator's default facing (+y)."""
    p = m.positions
    f = horizontal(np.cross(p[:, J["l_shoulder"]] - p[:, J["r_shoulder"]], UP))
    return np.arctan2(f[:, 1], f[:, 0]) - DEFAULT_WORKCELL.operator_yaw


def trunk_lean(m) -> np.ndarray:
    """Angle (rad) of the pelvis-neck line from vertical."""
    v = m.positions[:, J["neck"]] - m.positions[:, J["pelvis"]]
    return np.arccos(v[:, 2] / np.linalg.norm(v, axis=-1))


def test_heavy_carries_are_two_handed_with_a_strong_turn(clips):
    for s in SEEDS:
        m = clips[("span_heavy", s)]
        assert trunk_yaw(m).max() > np.deg2rad(45)  # turns left, its back to the robot
        light = clips[("span_light", s)]
        assert trunk_yaw(light).max() < trunk_yaw(m).max()
        assert gripping(m) > 0.85 and gripping(light) < 0.5


def gripping(m) -> float:
    """Fraction of the frames with the right hand out at work where the hands are a tile's
    width (2 x 0.14 m) apart."""
    p = m.positions
    working = np.linalg.norm((p[:, J["r_wrist"]] - p[:, J["pelvis"]])[:, :2], axis=-1) > 0.5
    gap = np.linalg.norm(p[working, J["r_wrist"]] - p[working, J["l_wrist"]], axis=-1)
    return float(np.mean(np.abs(gap - 0.28) < 0.04))


def test_polishing_bends_over_the_tile(clips):
    for s in SEEDS:
        lean = trunk_lean(clips[("polish", s)])
        assert np.median(lean) > np.deg2rad(25)  # operator 22 cm behind the bench edge
        assert np.median(lean) > np.median(trunk_lean(clips[("lift", s)]))


def test_hammer_swings_repeat_quickly(clips):
    m = clips[("hammer", 0)]
    z = m.positions[:, J["r_wrist"], 2]
    vz = np.diff(z) * m.fps
    strikes = np.sum((vz[1:] < -0.5) & (vz[:-1] >= -0.5))  # downswings started
    assert strikes > 40  # more than 40 blows a minute
    left = m.positions[:, J["l_wrist"]]
    assert np.median(np.linalg.norm(np.diff(left, axis=0), axis=-1) * m.fps) < 0.1


def test_config_controls_duration_tempo_and_placement():
    short = generate("span_light", 0, ProceduralConfig(duration=10.0))
    assert short.num_frames == 250
    slow = generate("span_light", 0, ProceduralConfig(speed_scale=0.6))
    fast = generate("span_light", 0, ProceduralConfig(speed_scale=1.4))
    assert np.percentile(wrist_speeds(fast), 99) > 1.3 * np.percentile(wrist_speeds(slow), 99)
    still = generate("span_light", 0, ProceduralConfig(sway=0.0, position_jitter=0.0))
    assert np.allclose(still.metadata["operator_position"], DEFAULT_WORKCELL.operator_position)
    cell = replace(DEFAULT_WORKCELL, operator_position=(0.1, -0.7))
    moved = generate("span_light", 0, workcell=cell)
    pelvis = moved.positions[:, J["pelvis"], :2].mean(axis=0)
    assert np.linalg.norm(pelvis - (0.1, -0.7)) < 0.2


def test_bad_specs_and_seeds_raise_motion_errors():
    with pytest.raises(MotionError, match="place-hp"):
        load("procedural:hammering")
    with pytest.raises(MotionError, match="span_light"):
        load("procedural:")
    for bad in ("procedural:hammer:abc", "procedural:hammer:-1", "procedural:hammer:1.5",
                "procedural:hammer:3:4", "procedural:hammer: 3"):
        with pytest.raises(MotionError, match="seed"):
            load(bad)
    for seed in (1.5, -1, True, "3", None):
        with pytest.raises(MotionError, match="seed"):
            generate("hammer", seed)
    with pytest.raises(MotionError, match="hammer"):
        generate("Hammer", 0)


@pytest.mark.parametrize("kwargs", [
    {"duration": 0.0}, {"duration": float("nan")}, {"stature_range": (1.9, 1.6)},
    {"stature_range": (1.0, 1.8)}, {"stature_range": 1.7}, {"speed_scale": 10.0},
    {"workspace_reach_fraction": 1.5}, {"sway": "x"}, {"max_lean": -0.1},
    {"reach_fraction": True}, {"sites": None},
])
def test_out_of_range_config_raises_config_error(kwargs):
    with pytest.raises(ConfigError, match=next(iter(kwargs))):
        ProceduralConfig(**kwargs)


def test_config_of_the_wrong_type_is_refused():
    with pytest.raises(ConfigError, match="ProceduralConfig"):
        generate("hammer", 0, config={"duration": 5.0})


def _positions_digest(motion) -> str:
    """SHA-256 of the positions rounded to 1 um (-0.0 folded to 0.0): portable across CPUs,
    yet any change to the generator's arithmetic or random draws changes it."""
    return hashlib.sha256((np.round(motion.positions, 6) + 0.0).tobytes()).hexdigest()[:16]


#: Digests of 20 s clips recorded before ``procedural.py`` was split into a package: the split
#: (and any later refactoring) must keep every generated motion identical.
RECORDED_DIGESTS = {
    "hammer:0": "d7fb785a7546fd5b",
    "hammer:7": "42cea29c40236bdb",
    "hammer:1000003": "3603c972ef755990",
    "lift:0": "a62367ddc7c88736",
    "lift:7": "d8b2aef97170a7a0",
    "lift:1000003": "52e956e26dd67d0d",
    "place-hp:0": "bf9ae3ee9ce9da06",
    "place-hp:7": "b7b035995c16ba43",
    "place-hp:1000003": "1e71c3cd5ddc0b50",
    "place-lp:0": "f0abef15da6bc8b1",
    "place-lp:7": "2d9ae5d07494b574",
    "place-lp:1000003": "b176aa1193a6a584",
    "polish:0": "768f33ef8786a13c",
    "polish:7": "720cd6d1c63c33f1",
    "polish:1000003": "559c58ae510fad1a",
    "span_heavy:0": "c33d3d30cb215d12",
    "span_heavy:7": "b8522046c73ee638",
    "span_heavy:1000003": "74a414453aac899a",
    "span_light:0": "b604ed9fa4bc94c3",
    "span_light:7": "03a0985a59507762",
    "span_light:1000003": "9433e208d58beb93",
}


@pytest.mark.parametrize("key", sorted(RECORDED_DIGESTS))
def test_generated_motion_matches_the_recorded_digest(key):
    action, seed = key.rsplit(":", 1)
    motion = generate(action, int(seed), ProceduralConfig(duration=20.0))
    assert _positions_digest(motion) == RECORDED_DIGESTS[key]
