"""Foot lock: a synthetic leg with a known slide, and real Bandai-Namco-2 windows with injected sliding."""

from __future__ import annotations

import numpy as np
import pytest

from flowkit_motion.cli import main
from flowkit_motion.data import load_dataset, load_samples, skeleton_from_hierarchy
from flowkit_motion.eval.footlock import contact_segments, foot_lock
from flowkit_motion.eval.plausibility import measure_plausibility, standing_actions

NAMES = [
    "Hips",
    "Spine",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "LeftToe",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
    "RightToe",
]
PARENTS = [-1, 0, 0, 2, 3, 4, 0, 6, 7, 8]
POSE = np.array(
    [
        [0.0, 0.9, 0.0],
        [0.0, 1.3, 0.0],
        [0.1, 0.9, 0.0],
        [0.1, 0.5, 0.05],  # knees bent forward
        [0.1, 0.08, 0.0],
        [0.1, 0.0, 0.12],
        [-0.1, 0.9, 0.0],
        [-0.1, 0.5, 0.05],
        [-0.1, 0.08, 0.0],
        [-0.1, 0.0, 0.12],
    ]
)
SKEL = skeleton_from_hierarchy(NAMES, PARENTS, [POSE[j] - (POSE[p] if p >= 0 else 0) for j, p in enumerate(PARENTS)])
BONES = [(j, p) for j, p in enumerate(PARENTS) if p >= 0]


def lengths(x: np.ndarray) -> np.ndarray:
    return np.stack([np.linalg.norm(x[..., j, :] - x[..., p, :], axis=-1) for j, p in BONES], axis=-1)


def test_contact_runs():
    c = np.array([[True, True, False, True, True, True], [True] * 6])
    assert contact_segments(c, 3) == [(0, 3, 6), (1, 0, 6)]
    assert contact_segments(c, 2) == [(0, 0, 2), (0, 3, 6), (1, 0, 6)]
    assert contact_segments(~c, 1) == [(0, 2, 3)]


def test_a_sliding_foot_is_held_still_and_no_bone_changes_length():
    x = np.broadcast_to(POSE, (1, 40) + POSE.shape).copy()
    slide = np.zeros(40)
    slide[10:30] = np.arange(20) * 0.01  # the left foot slides 1 cm per frame (0.2 m/s at 20 fps), then rests
    slide[30:] = slide[29]
    for j in (4, 5):  # ankle and toe: a rigid foot sliding along z, within the leg's reach
        x[0, :, j, 2] += slide
    locked = foot_lock(x, SKEL, blend=0)
    toe = locked[0, :, 5]
    # one contact run (the whole motion): the toe is held where it was slowest (its first frame)
    assert np.abs(toe[:, [0, 2]] - toe[0, [0, 2]]).max() < 1e-9
    np.testing.assert_allclose(toe[:, 1], x[0, :, 5, 1], atol=1e-12)  # heights are kept
    np.testing.assert_allclose(lengths(locked), lengths(x), atol=1e-9)  # every bone, every frame
    np.testing.assert_allclose(locked[0, :, [0, 1, 2, 6, 7, 8, 9]], x[0, :, [0, 1, 2, 6, 7, 8, 9]], atol=1e-12)
    moved = np.linalg.norm(locked[0, :, 3] - x[0, :, 3], axis=-1)
    assert moved[:11].max() < 1e-9 and moved[21:].min() > 1e-3  # the knee bends only where the foot was moved
    # a blend fades the lock in and out: the ends of the run keep part of the slide
    soft = foot_lock(x, SKEL, blend=3)
    assert np.abs(soft[0, 20, 5] - locked[0, 20, 5]).max() < 1e-9 and soft[0, -1, 5, 2] > locked[0, -1, 5, 2]
    # a foot 6 cm up is no contact: nothing moves
    lifted = x.copy()
    lifted[0, :, 4:6, 1] += 0.06  # the right toe stays the lowest
    np.testing.assert_allclose(foot_lock(lifted, SKEL, feet=["LeftToe", "RightToe"]), lifted, atol=1e-12)


def test_bad_input_is_named():
    x = np.broadcast_to(POSE, (1, 10) + POSE.shape).copy()
    with pytest.raises(ValueError, match=r"positions: expected \(N, T, 10, 3\)"):
        foot_lock(x[0], SKEL)
    with pytest.raises(ValueError, match="min_frames"):
        foot_lock(x, SKEL, min_frames=0)
    with pytest.raises(ValueError, match="feet: 'Spine' has no ankle, knee and hip"):
        foot_lock(x, SKEL, feet=["Spine"])
    with pytest.raises(ValueError, match="feet: .*'Heel'"):
        foot_lock(x, SKEL, feet=["Heel"])


def test_injected_sliding_on_real_windows_is_locked_and_bones_keep_their_lengths(shared_data):
    test = load_dataset("bandai-namco-2", split="test")
    x, y = test.windows(60, mode="eval")
    x = x.astype(np.float64)
    t = np.arange(60) / test.fps
    # the whole body swaying 5 cm along x at 3 Hz and 3 cm along z at 2 Hz: feet on the floor slide up to 1 m/s
    sway = np.stack([0.05 * np.sin(2 * np.pi * 3 * t), 0 * t, 0.03 * np.cos(2 * np.pi * 2 * t)], axis=-1)
    slid = x + sway[None, :, None, :]
    locked = foot_lock(slid, test.skeleton)
    standing = standing_actions(test)

    def measure(z):
        return measure_plausibility(z, test.skeleton, test.fps, y, test.label_names, standing=standing).summary()["all"]

    real, before, after = measure(x), measure(slid), measure(locked)
    # measured: skating 0.098 real, 0.593 slid, 0.108 locked; standing feet moving 0.0003, 1.0, 0.097
    assert before["skating"]["mean"] > 5 * real["skating"]["mean"]
    assert after["skating"]["mean"] < 0.25 * before["skating"]["mean"]
    assert after["contact_moving"]["mean"] < 0.2 * before["contact_moving"]["mean"]
    np.testing.assert_allclose(lengths_of(locked, test.skeleton), lengths_of(slid, test.skeleton), atol=1e-6)


def lengths_of(x: np.ndarray, skel) -> np.ndarray:
    return np.stack(
        [np.linalg.norm(x[..., j, :] - x[..., p, :], axis=-1) for j, p in enumerate(skel.parents) if p >= 0], axis=-1
    )


def test_sample_foot_lock_writes_the_cleaned_motions_beside_the_models_own(tmp_path, capsys):
    out = tmp_path / "gen.npz"
    args = ["sample", "--pretrained", "bandai-namco-2", "--n", "40", "--label", "walk", "--no-progress"]
    assert main(args + ["--out", str(tmp_path / "plain.npz")]) == 0
    assert main(args + ["--foot-lock", "--out", str(out)]) == 0
    assert "foot-lock clean-up written to" in capsys.readouterr().out
    own, plain, locked = (
        load_samples(out),
        load_samples(tmp_path / "plain.npz"),
        load_samples(tmp_path / "gen.footlock.npz"),
    )
    np.testing.assert_array_equal(own.positions, plain.positions)  # --out keeps the model's own motions
    assert list(locked.labels) == list(own.labels)
    skel = own.skeleton
    before = measure_plausibility(own.positions, skel, own.fps)
    after = measure_plausibility(locked.positions, skel, own.fps)
    assert after.skating.mean() < before.skating.mean()
    np.testing.assert_allclose(lengths_of(locked.positions, skel), lengths_of(own.positions, skel), atol=2e-5)
    assert main(args + ["--foot-lock", "--out", str(out)]) == 2  # both files exist: refused without --overwrite
