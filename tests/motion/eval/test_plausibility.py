"""Plausibility measures: synthetic motions with known answers, a loop-by-loop reference of
GMD's skating ratio, and real Bandai-Namco-2 windows."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from flowkit_motion.data import get_skeleton, load_dataset, skeleton_from_hierarchy
from flowkit_motion.eval.plausibility import (
    METRICS,
    floor_height,
    foot_joints,
    measure_plausibility,
    standing_actions,
)

FPS = 20.0
# a small standing figure: hips 0.9 m up, each leg hip -> ankle -> toe, toes on the floor (y = 0)
NAMES = ["Hips", "Spine", "Head", "LeftUpLeg", "LeftFoot", "LeftToe", "RightUpLeg", "RightFoot", "RightToe"]
PARENTS = [-1, 0, 1, 0, 3, 4, 0, 6, 7]
POSE = np.array(
    [
        [0.0, 0.9, 0.0],
        [0.0, 1.2, 0.0],
        [0.0, 1.6, 0.0],
        [0.1, 0.9, 0.0],
        [0.1, 0.08, 0.0],
        [0.1, 0.0, 0.12],
        [-0.1, 0.9, 0.0],
        [-0.1, 0.08, 0.0],
        [-0.1, 0.0, 0.12],
    ]
)
OFFSETS = [POSE[j] - (POSE[p] if p >= 0 else 0.0) for j, p in enumerate(PARENTS)]
SKEL = skeleton_from_hierarchy(NAMES, PARENTS, OFFSETS, name="test-figure")
LTOE, RTOE = NAMES.index("LeftToe"), NAMES.index("RightToe")


def still(n: int = 1, t: int = 60) -> np.ndarray:
    return np.broadcast_to(POSE, (n, t) + POSE.shape).copy()


def test_feet_come_from_the_names():
    assert foot_joints(SKEL) == (LTOE, RTOE)
    smpl = get_skeleton("smpl-24")
    assert [smpl.joint_names[j] for j in foot_joints(smpl)] == ["left_foot", "right_foot"]
    # a toe chain of two joints: the last one touches the floor
    s = skeleton_from_hierarchy(["Hips", "LeftToeBase", "LeftToe_End", "RightToeBase"], [-1, 0, 1, 0])
    assert foot_joints(s) == (2, 3)
    assert foot_joints(SKEL, ["LeftFoot", "RightFoot"]) == (4, 7)
    with pytest.raises(ValueError, match="feet: .*'Heel'"):
        foot_joints(SKEL, ["Heel"])
    # no such names: the lowest end joints of the rest pose (not the head, the other end joint)
    anonymous = skeleton_from_hierarchy([f"j{k}" for k in range(len(NAMES))], PARENTS, OFFSETS)
    assert foot_joints(anonymous) == (LTOE, RTOE)
    with pytest.raises(ValueError, match="feet: no toe, foot or ankle joint by name and no rest pose"):
        foot_joints(skeleton_from_hierarchy(["a", "b"], [-1, 0]))


def test_rigid_body_at_constant_velocity_has_no_acceleration_jerk_or_stretch():
    x = still(2) + np.arange(60)[None, :, None, None] * np.array([0.03, 0.0, -0.04])
    x[0, ..., 1] += 0.2
    p = measure_plausibility(x, SKEL, FPS, floor=0.0)
    for m in ("acceleration", "jerk", "root_acceleration", "root_jerk", "bone_std", "bone_std_max", "bone_deviation"):
        assert np.abs(getattr(p, m)).max() < 1e-9, m
    # the first body is 20 cm up: floating 20 cm, no penetration
    np.testing.assert_allclose(p.floating, [20.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(p.penetration, [0.0, 0.0], atol=1e-9)


def test_constant_acceleration_and_a_cubic_have_their_closed_forms():
    t = np.arange(60) / FPS
    a = 2.0  # m/s^2 along x: 2nd differences are exact for a parabola
    x = still(1) + (0.5 * a * t**2)[None, :, None, None] * np.array([1.0, 0.0, 0.0])
    p = measure_plausibility(x, SKEL, FPS)
    assert p.acceleration[0] == pytest.approx(a, rel=1e-9)
    assert p.root_acceleration[0] == pytest.approx(a, rel=1e-9)
    assert p.jerk[0] == pytest.approx(0.0, abs=1e-6)
    j = 30.0  # m/s^3 along z: 3rd differences are exact for a cubic
    x = still(1) + (j * t**3 / 6)[None, :, None, None] * np.array([0.0, 0.0, 1.0])
    p = measure_plausibility(x, SKEL, FPS)
    assert p.jerk[0] == pytest.approx(j, rel=1e-9)
    assert p.root_jerk[0] == pytest.approx(j, rel=1e-9)
    # a vertical cubic is no horizontal root jerk
    x = still(1) + (j * t**3 / 6)[None, :, None, None] * np.array([0.0, 1.0, 0.0])
    p = measure_plausibility(x, SKEL, FPS, floor=0.0)
    assert p.jerk[0] == pytest.approx(j, rel=1e-9) and p.root_jerk[0] == pytest.approx(0.0, abs=1e-6)


def test_a_toe_sliding_at_a_known_speed_skates_at_that_speed_and_share():
    x = still(1)
    v = 2.0  # m/s along x for transitions 10..29 (frames 10..30 move), then it rests
    steps = np.zeros(59)
    steps[9:29] = v / FPS
    x[0, 1:, LTOE, 0] += np.cumsum(steps)
    p = measure_plausibility(x, SKEL, FPS)
    assert p.skating[0] == pytest.approx(20 / 59)
    assert p.skate_speed[0] == pytest.approx(v)
    # the same slide 6 cm above the lowest toe is no contact, so no skating
    lifted = x.copy()
    lifted[0, :, LTOE, 1] += 0.06
    q = measure_plausibility(lifted, SKEL, FPS)
    assert q.skating[0] == 0.0 and math.isnan(q.skate_speed[0])
    # 0.4 m/s is below the 0.5 m/s threshold
    slow = still(1)
    slow[0, 1:, LTOE, 0] += np.cumsum(np.full(59, 0.4 / FPS))
    assert measure_plausibility(slow, SKEL, FPS).skating[0] == 0.0


def test_a_whole_motion_of_sliding_counts_its_first_and_last_frames():
    # GMD pads the 5-frame average with zeros: at the ends it is 3/5 of the speed (0.6 > 0.5 m/s at 1 m/s)
    x = still(1)
    x[0, :, RTOE, 2] += np.arange(60) * (1.0 / FPS)
    p = measure_plausibility(x, SKEL, FPS)
    assert p.skating[0] == 1.0 and p.skate_speed[0] == pytest.approx(1.0)
    x = still(1)
    x[0, :, RTOE, 2] += np.arange(60) * (0.8 / FPS)  # 0.48 m/s at both ends: those two frames do not skate
    assert measure_plausibility(x, SKEL, FPS).skating[0] == pytest.approx(57 / 59)


def gmd_skating_reference(toes: np.ndarray, fps: float) -> np.ndarray:
    """GMD's calculate_skating_ratio written out frame by frame (toes (N, T, F, 3), the
    heights relative to each motion's lowest toe)."""
    n, t, f, _ = toes.shape
    out = np.zeros(n)
    for i in range(n):
        low = min(toes[i, k, j, 1] for k in range(t) for j in range(f))
        speeds = [
            [math.hypot(*(toes[i, k + 1, j, [0, 2]] - toes[i, k, j, [0, 2]])) * fps for j in range(f)]
            for k in range(t - 1)
        ]
        skating = 0
        for k in range(t - 1):
            hit = False
            for j in range(f):
                avg = sum(speeds[q][j] for q in range(k - 2, k + 3) if 0 <= q < t - 1) / 5
                touch = toes[i, k, j, 1] - low < 0.05 and toes[i, k + 1, j, 1] - low < 0.05
                hit |= touch and speeds[k][j] > 0.5 and avg > 0.5
            skating += hit
        out[i] = skating / (t - 1)
    return out


def test_skating_matches_a_frame_by_frame_reference_of_gmds_definition():
    rng = np.random.default_rng(0)
    x = still(6, 40)
    # toes wandering near the floor at speeds around the thresholds
    x[:, :, [LTOE, RTOE]] += np.cumsum(rng.normal(0, [0.03, 0.012, 0.03], size=(6, 40, 2, 3)), axis=1)
    p = measure_plausibility(x, SKEL, FPS)
    ref = gmd_skating_reference(x[:, :, [LTOE, RTOE]], FPS)
    np.testing.assert_allclose(p.skating, ref, atol=1e-12)
    assert 0 < ref.min() and ref.max() < 1  # the case is not degenerate


def test_standing_foot_movement_counts_contact_frames_moving_more_than_2_5_mm():
    x = still(1)
    steps = np.where(np.arange(59) % 2 == 0, 0.003, 0.002)  # 3 mm and 2 mm per frame, alternately
    x[0, 1:, LTOE, 0] += np.cumsum(steps)
    p = measure_plausibility(x, SKEL, FPS)
    # contact toe-frames: 2 toes x 59; moving > 2.5 mm: 30 of the left toe's
    assert p.contact_moving[0] == pytest.approx(30 / 118)
    assert p.skating[0] == 0.0  # 5 cm/s is no skating
    # vertical movement is not horizontal movement
    y = still(1)
    y[0, 1:, LTOE, 1] += np.cumsum(np.full(59, 0.0004))
    assert measure_plausibility(y, SKEL, FPS).contact_moving[0] == 0.0


def test_a_stretched_bone_has_the_known_std_and_deviation():
    x = still(1)
    head, spine = NAMES.index("Head"), NAMES.index("Spine")
    d = 0.02  # the neck bone (0.4 m) alternately 2 cm longer and shorter
    x[0, :, head, 1] += np.where(np.arange(60) % 2 == 0, d, -d)
    p = measure_plausibility(x, SKEL, FPS)
    bones = len(NAMES) - 1
    assert p.bone_std_max[0] == pytest.approx(d * 1000)
    assert p.bone_std[0] == pytest.approx(d * 1000 / bones)
    rest = np.linalg.norm(POSE[head] - POSE[spine])
    assert p.bone_deviation[0] == pytest.approx(d / rest * 100 / bones)
    # a skeleton without rest offsets has no deviation, but still a std
    bare = skeleton_from_hierarchy(NAMES, PARENTS, name="bare")
    q = measure_plausibility(x, bare, FPS)
    assert math.isnan(q.bone_deviation[0]) and q.bone_std_max[0] == pytest.approx(d * 1000)


def test_a_body_below_the_floor_by_a_known_depth():
    x = still(3)
    x[1] -= [0.0, 0.035, 0.0]  # 3.5 cm into the floor
    x[2, 30:] -= [0.0, 0.01, 0.0]  # half of it 1 cm into the floor
    p = measure_plausibility(x, SKEL, FPS, floor=0.0)
    np.testing.assert_allclose(p.penetration, [0.0, 3.5, 0.5], atol=1e-9)
    np.testing.assert_allclose(p.floating, 0.0, atol=1e-9)
    # without a floor, the motions' own (median of their lowest foot heights) is used
    assert measure_plausibility(x, SKEL, FPS).floor == pytest.approx(floor_height(x, SKEL)) == pytest.approx(-0.01)


def test_a_frame_mask_measures_only_the_frames_it_marks():
    rng = np.random.default_rng(1)
    x = still(4) + np.cumsum(rng.normal(0, 0.01, size=(4, 60, len(NAMES), 3)), axis=1)
    mask = np.arange(60) >= 20
    whole = measure_plausibility(x, SKEL, FPS, floor=0.0)
    part = measure_plausibility(x, SKEL, FPS, floor=0.0, frames=mask)
    # a jerk needs frames t-3..t: the masked frames 20..59 are the frames 3.. of x[:, 17:]
    tail = measure_plausibility(x[:, 17:], SKEL, FPS, floor=0.0, frames=np.arange(43) >= 3)
    for m in ("jerk", "acceleration", "root_jerk", "penetration", "floating", "bone_std", "bone_deviation"):
        np.testing.assert_allclose(getattr(part, m), getattr(tail, m), rtol=1e-12, err_msg=m)
    assert not np.allclose(part.jerk, whole.jerk)
    # per motion masks; a motion with no frame left has NaN
    per = np.zeros((4, 60), dtype=bool)
    per[:3] = mask
    q = measure_plausibility(x, SKEL, FPS, floor=0.0, frames=per)
    np.testing.assert_allclose(q.jerk[:3], part.jerk[:3])
    assert math.isnan(q.jerk[3])
    with pytest.raises(ValueError, match="frames: expected shape"):
        measure_plausibility(x, SKEL, FPS, frames=np.ones(59, dtype=bool))
    with pytest.raises(ValueError, match="frames: expected a boolean mask"):
        measure_plausibility(x, SKEL, FPS, frames=np.ones(60))


def test_summary_averages_actions_equally_with_intervals():
    rng = np.random.default_rng(2)
    x = still(7)
    steps = rng.uniform(0.0, 0.006, size=(7, 59))
    x[:, 1:, LTOE, 0] += np.cumsum(steps, axis=1)  # a different standing-foot drift per motion
    labels = np.array([0, 0, 0, 0, 0, 1, 1])
    p = measure_plausibility(x, SKEL, FPS, labels, ["stand", "wave"], standing=["wave"], floor=0.0)
    s = p.summary()
    assert s["metrics"] == list(METRICS)
    a, b = p.contact_moving[:5], p.contact_moving[5:]
    assert s["actions"]["stand"]["contact_moving"]["mean"] == pytest.approx(a.mean())
    assert s["actions"]["stand"]["contact_moving"]["interval"] == pytest.approx(1.96 * a.std(ddof=1) / math.sqrt(5))
    # over all actions: the standing action alone for contact_moving, the mean of action means elsewhere
    assert s["all"]["contact_moving"]["mean"] == pytest.approx(b.mean())
    j = p.jerk
    assert s["all"]["jerk"]["mean"] == pytest.approx((j[:5].mean() + j[5:].mean()) / 2)
    se = math.sqrt(j[:5].var(ddof=1) / 5 + j[5:].var(ddof=1) / 2) / 2
    assert s["all"]["jerk"]["interval"] == pytest.approx(1.96 * se)
    # skate_speed: no motion skates, so no value (not 0)
    assert s["all"]["skate_speed"]["mean"] is None and s["all"]["skate_speed"]["n"] == 0
    assert p.motion(0)["skate_speed"] is None and p.motion(0)["jerk"] == pytest.approx(j[0])
    # unlabelled: plain means, and no standing-foot figure
    u = measure_plausibility(x, SKEL, FPS, floor=0.0).summary()
    assert u["all"]["jerk"]["mean"] == pytest.approx(j.mean()) and u["all"]["contact_moving"]["mean"] is None


def test_bad_input_names_the_argument():
    x = still(2)
    with pytest.raises(ValueError, match=r"positions: expected \(N, T, J, 3\)"):
        measure_plausibility(x[0], SKEL, FPS)
    with pytest.raises(ValueError, match="positions: 9 joints, skeleton 'smpl-24' has 24"):
        measure_plausibility(x, "smpl-24", FPS)
    with pytest.raises(ValueError, match="positions: 3 frames"):
        measure_plausibility(x[:, :3], SKEL, FPS)
    bad = x.copy()
    bad[0, 0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="positions: contains NaN"):
        measure_plausibility(bad, SKEL, FPS)
    with pytest.raises(ValueError, match="fps: expected a positive number"):
        measure_plausibility(x, SKEL, 0.0)
    with pytest.raises(ValueError, match=r"labels: expected shape \(2,\)"):
        measure_plausibility(x, SKEL, FPS, [0], ["a"])
    with pytest.raises(ValueError, match="standing: \\['run'\\] are not action names"):
        measure_plausibility(x, SKEL, FPS, [0, 0], ["walk"], standing=["run"])


def test_real_bandai_windows(shared_data):
    test = load_dataset("bandai-namco-2", split="test")
    standing = standing_actions(test)
    assert standing == [n for n in test.label_names if n.startswith(("wave", "raise-up"))] and len(standing) == 6
    x, y = test.windows(60, mode="eval")
    p = measure_plausibility(x, test.skeleton, test.fps, y, test.label_names, standing=standing)
    s = p.summary()["all"]
    assert p.feet == ["Toes_L", "Toes_R"]
    # the parsed clips are FK of rigid bones on the rest skeleton
    assert s["bone_std"]["mean"] < 0.01 and s["bone_std_max"]["mean"] < 0.01 and s["bone_deviation"]["mean"] < 0.01
    # measured 0.098 (GMD's ratio), standing feet 0.0003, jerk 63 m/s^3, root jerk 26 m/s^3
    assert 0.08 < s["skating"]["mean"] < 0.12
    assert s["contact_moving"]["mean"] < 0.01
    assert 55 < s["jerk"]["mean"] < 70 and 22 < s["root_jerk"]["mean"] < 30
    # walks skate more than standing actions; each figure is per action with an interval
    acts = p.summary()["actions"]
    assert acts["run"]["skating"]["mean"] > acts["wave-left-hand"]["skating"]["mean"]
    assert all(acts[a]["jerk"]["interval"] > 0 for a in acts)


def test_a_thousand_motions_take_under_two_seconds():
    rng = np.random.default_rng(3)
    skel = get_skeleton("bandai-namco-2")
    x = np.cumsum(rng.normal(0, 0.01, size=(1000, 60, skel.num_joints, 3)), axis=1)
    labels = rng.integers(0, 10, size=1000)
    names = [f"a{k}" for k in range(10)]
    start = time.perf_counter()
    measure_plausibility(x, skel, FPS, labels, names, standing=names[:3], floor=0.0).summary()
    # measured 0.25-0.33 s on a loaded 2-core machine; the goal is 2 s
    assert time.perf_counter() - start < 2.0
