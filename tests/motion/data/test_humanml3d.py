"""HumanML3D reader: recovery from the 263-dim features against the REAL sample's joints."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from flowkit_motion.data import load_dataset
from flowkit_motion.data.humanml3d import read_features, read_joints, recover_from_ric, recover_root


@pytest.fixture()
def sample(shared_data):
    return shared_data / "humanml3d-sample"


def test_recover_from_ric_matches_real_joints(sample):
    feats = read_features(sample / "new_joint_vecs" / "012314.npy")
    joints = read_joints(sample / "new_joints" / "012314.npy")
    assert feats.shape == (170, 263) and joints.shape == (170, 22, 3)
    rec = recover_from_ric(feats)
    # HumanML3D stored both in float32; we measured 2.1e-7 m worst case
    np.testing.assert_allclose(rec, joints, atol=1e-5)
    assert np.abs(joints).max() > 0.5  # a real motion, not a degenerate zero clip


def test_recovery_is_batched(sample):
    feats = read_features(sample / "new_joint_vecs" / "012314.npy")
    batch = np.stack([feats, feats[::-1].copy()])
    rec = recover_from_ric(batch)
    np.testing.assert_allclose(rec[0], recover_from_ric(feats), atol=1e-12)
    np.testing.assert_allclose(rec[1], recover_from_ric(feats[::-1].copy()), atol=1e-12)


def test_root_heading_integration_closed_form():
    T = 8
    x = np.zeros((T, 263))
    x[:, 0] = 0.1  # constant angular velocity
    x[:, 2] = 1.0  # unit forward (z) velocity in the facing frame
    x[:, 3] = 0.9  # root height
    inv, root = recover_root(x)
    ang = np.concatenate([[0.0], np.cumsum(np.full(T - 1, 0.1))])
    # heading quaternion (cos a, 0, sin a, 0) rotates by 2a; its inverse by -2a about Y
    expected_step = np.stack([np.sin(-2 * ang), np.zeros(T), np.cos(-2 * ang)], 1)
    ref = np.concatenate([[np.zeros(3)], np.cumsum(expected_step[1:], 0)])
    ref[:, 1] = 0.9
    np.testing.assert_allclose(root, ref, atol=1e-12)


def test_normalised_features_round_trip(sample, tmp_path):
    mean, std = np.load(sample / "Mean.npy"), np.load(sample / "Std.npy")
    raw = np.load(sample / "new_joint_vecs" / "012314.npy")
    np.save(tmp_path / "n.npy", ((raw - mean) / std).astype(np.float32))
    back = read_features(tmp_path / "n.npy", mean=mean, std=std)
    np.testing.assert_allclose(back, raw, atol=1e-4)


def test_dataset_from_joints_or_features_agree(sample, tmp_path):
    a = load_dataset("humanml3d", root=sample, source="joints")
    b = load_dataset("humanml3d", root=sample, source="features")
    assert a.names == b.names == ["012314"] and a.fps == 20.0
    assert a.skeleton.name == "humanml3d-22" and (a.labels == -1).all()
    np.testing.assert_allclose(a.positions[0], b.positions[0], atol=1e-5)
    x, y = a.windows(60)
    assert x.shape == (1, 60, 22, 3) and y.tolist() == [-1]


def test_bad_files(tmp_path):
    np.save(tmp_path / "f.npy", np.zeros((10, 100), np.float32))
    with pytest.raises(ValueError, match="f.npy"):
        read_features(tmp_path / "f.npy")
    np.save(tmp_path / "j.npy", np.full((4, 22, 3), np.nan, np.float32))
    with pytest.raises(ValueError, match="j.npy.*NaN"):
        read_joints(tmp_path / "j.npy")
    (tmp_path / "new_joints").mkdir()
    shutil.copy(tmp_path / "j.npy", tmp_path / "new_joints" / "bad.npy")
    with pytest.warns(UserWarning, match="skipped 1"):
        clips = load_dataset("humanml3d", root=tmp_path, on_error="skip")
    assert len(clips) == 0 and clips.skipped[0][0] == "bad.npy"


def test_bvh_export_of_real_humanml3d_joints(sample, tmp_path):
    """Real SMPL-derived joints (rigid bones, no stored rest pose) survive BVH export."""
    from flowkit_motion.data import get_skeleton, read_bvh, write_bvh

    joints = read_joints(sample / "new_joints" / "012314.npy")
    skel = get_skeleton("humanml3d-22")
    back = read_bvh(write_bvh(tmp_path / "h.bvh", joints, skel, fps=20))
    idx = [back.joint_names.index(n) for n in skel.joint_names]  # file order is depth-first
    np.testing.assert_allclose(back.positions[:, idx], joints, atol=1e-4)  # measured 1.5e-6 m
