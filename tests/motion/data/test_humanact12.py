"""HumanAct12 readers on fixtures generated in the documented formats (the real release is absent)."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest

from flowkit_motion.data import load_dataset
from flowkit_motion.data.humanact12 import CLASS_NAMES, label_from_filename


def _clips(n, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.normal(size=(int(rng.integers(30, 90)), 24, 3)).astype(np.float32) for _ in range(n)]


def test_label_from_filename():
    assert label_from_filename("P01G01R01F0069T0143A0101.npy") == 0
    assert label_from_filename("P12G02R03F0001T0099A1204.npy") == 11
    assert label_from_filename("P03G01R02F0410T0489A0804.npy") == 7
    for bad in (
        "P01G01R01F0069T0143A1301.npy",
        "x.npy",
        "P01G01R01F0069T0143A0101.npz",
        "P01G01R01F0069T0143A0001.npy",
    ):
        with pytest.raises(ValueError):
            label_from_filename(bad)


def test_pickle_format(tmp_path):
    joints = _clips(24)
    y = np.arange(24) % 12
    d = {"poses": [np.zeros((j.shape[0], 72), np.float32) for j in joints], "joints3D": joints, "y": y.tolist()}
    path = tmp_path / "humanact12poses.pkl"
    path.write_bytes(pickle.dumps(d))
    clips = load_dataset("humanact12", root=path)
    assert len(clips) == 24 and clips.label_names == CLASS_NAMES and len(CLASS_NAMES) == 12
    assert clips.skeleton.name == "smpl-24" and clips.fps == 20.0
    np.testing.assert_array_equal(clips.labels, y)
    for a, b in zip(clips.positions, joints):
        np.testing.assert_array_equal(a, b)
    tr = load_dataset("humanact12", split="train", root=path)
    te = load_dataset("humanact12", split="test", root=path)
    assert len(tr) + len(te) == 24 and set(tr.names).isdisjoint(te.names)
    assert sorted(set(te.labels.tolist())) == list(range(12))  # stratified: every class in test


def test_pickle_refuses_code_and_bad_content(tmp_path):
    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    p = tmp_path / "evil.pkl"
    p.write_bytes(pickle.dumps({"joints3D": [Evil()], "y": [0]}))
    with pytest.raises(ValueError, match="evil.pkl"):
        load_dataset("humanact12", root=p)
    p.write_bytes(pickle.dumps({"joints3D": [np.zeros((5, 22, 3))], "y": [0]}))
    with pytest.raises(ValueError, match=r"joints3D\[0\]"):
        load_dataset("humanact12", root=p)
    p.write_bytes(pickle.dumps({"joints3D": [np.zeros((5, 24, 3))], "y": [12]}))
    with pytest.raises(ValueError, match="0-11"):
        load_dataset("humanact12", root=p)


def test_npy_folder_format(tmp_path):
    joints = _clips(6, seed=1)
    codes = ["0101", "0203", "0302", "1101", "1201", "0602"]
    for k, (j, c) in enumerate(zip(joints, codes)):
        np.save(tmp_path / f"P{k + 1:02d}G01R01F0001T{j.shape[0]:04d}A{c}.npy", j)
    clips = load_dataset("humanact12", root=tmp_path)
    assert len(clips) == 6
    by_name = dict(zip(clips.names, clips.labels.tolist()))
    for k, c in enumerate(codes):
        name = f"P{k + 1:02d}G01R01F0001T{joints[k].shape[0]:04d}A{c}"
        assert by_name[name] == int(c[:2]) - 1
    np.save(tmp_path / "P09G01R01F0001T0010A0101.npy", np.zeros((10, 24, 2)))
    (tmp_path / "notes.npy").write_bytes(b"junk")
    with pytest.raises(ValueError):
        load_dataset("humanact12", root=tmp_path)
    with pytest.warns(UserWarning, match="skipped 2"):
        clips = load_dataset("humanact12", root=tmp_path, on_error="skip")
    assert len(clips) == 6 and {s[0] for s in clips.skipped} == {"P09G01R01F0001T0010A0101.npy", "notes.npy"}
    x, y = clips.windows(60)
    assert x.shape == (6, 60, 24, 3)
