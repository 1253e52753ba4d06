"""Bandai-Namco-2 dataset: layout/archive sources, resampling, windows, cache, bad files, split."""

from __future__ import annotations

import json
import shutil
import tarfile
from pathlib import Path

import numpy as np
import pytest

from flowkit_motion.data import get_skeleton, load_dataset, read_bvh
from flowkit_motion.data.bandai import SPLIT_FILE, load_bandai
from flowkit_motion.data.clips import facing_angle, resample_linear
from flowkit_motion.data.split import make_split

FIX = Path(__file__).resolve().parents[1] / "fixtures" / "bandai-mini"


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("FLOWKIT_CACHE", str(d))
    return d


def test_fixture_layout_loads_with_labels_from_json(cache):
    clips = load_dataset("bandai-namco-2", split="all", root=FIX)
    assert len(clips) == 5 and clips.fps == 20.0
    assert clips.skeleton.num_joints == 21 and clips.skeleton.joint_names[0] == "Hips"
    for name, lab, sty in zip(clips.names, clips.labels, clips.styles):
        # file names are dataset-2_{content}_{style}_{id}; the labels come from the JSON + cfg
        _, content, style, _ = name.split("_")
        assert clips.label_names[lab] == content and clips.style_names[sty] == style
    assert len(clips.label_names) == 10 and len(clips.style_names) == 7


def test_resampling_hits_every_third_source_frame_exactly(cache):
    clips = load_bandai(root=FIX)
    for name, x20 in zip(clips.names, clips.positions):
        m = read_bvh(FIX / "data" / f"{name}.bvh")
        x30 = m.positions[:, 1:]
        assert x20.shape[0] == (x30.shape[0] - 1) * 2 // 3 + 1
        # t = k/20 s: even k lands on source frame 3k/2
        np.testing.assert_allclose(x20[::2], x30[::3][: len(x20[::2])], atol=1e-6)
        # odd k lies between frames 3k/2 -/+ 0.5: near their midpoint, bones rigid
        n = len(x20[1::2])
        mid = 0.5 * (x30[1::3][:n] + x30[2::3][:n])
        assert np.abs(x20[1::2] - mid).max() < 0.02
        par = np.array(clips.skeleton.parents)
        lengths = np.linalg.norm(x20[:, 1:] - x20[:, par[1:]], axis=-1)
        rest = np.linalg.norm(np.array(clips.skeleton.rest_offsets)[1:], axis=-1)
        np.testing.assert_allclose(lengths, np.broadcast_to(rest, lengths.shape), atol=2e-6)


def test_joint_space_resampling_matches_scipy_slerp():
    from scipy.spatial.transform import Rotation, Slerp

    from flowkit_motion.data.kinematics import forward_kinematics, resample_motion

    m = read_bvh(sorted((FIX / "data").glob("*.bvh"))[0])
    r = resample_motion(m, 20.0)
    T, J = m.local_rotations().shape[:2]
    t_src = np.arange(T) / 30.0
    t_dst = np.arange(r.num_frames) / 20.0
    rots = np.stack(
        [Slerp(t_src, Rotation.from_matrix(m.local_rotations()[:, j]))(t_dst).as_matrix() for j in range(J)], 1
    )
    trans = np.stack(
        [np.stack([np.interp(t_dst, t_src, m.local_translations()[:, j, a]) for a in range(3)], -1) for j in range(J)],
        1,
    )
    _, ref = forward_kinematics(rots, trans, m.parents)
    np.testing.assert_allclose(r.positions, ref, atol=1e-9)
    assert r.fps == 20.0


def test_resample_linear_closed_form():
    t30 = np.arange(10) / 30.0
    x = np.stack([3 * t30 + 1, t30**0 * 2], axis=1)  # linear signal -> exact at any t
    y = resample_linear(x, 30, 20)
    t20 = np.arange(len(y)) / 20.0
    assert len(y) == 7 and t20[-1] <= t30[-1]
    np.testing.assert_allclose(y[:, 0], 3 * t20 + 1, atol=1e-12)


def test_eval_windows_centred_padded_and_root_subtracted(cache):
    clips = load_bandai(root=FIX)
    x, y = clips.windows(60, mode="eval")
    assert x.shape == (5, 60, 21, 3) and x.dtype == np.float32
    np.testing.assert_array_equal(y, clips.labels)
    np.testing.assert_allclose(x[:, 0, 0], 0.0, atol=1e-6)  # first frame's root (xyz) at origin
    for i, p in enumerate(clips.positions):
        T = p.shape[0]
        s = max(T - 60, 0) // 2
        ref = p[s : s + 60] - p[s, 0]
        np.testing.assert_allclose(x[i, : len(ref)], ref, atol=1e-6)
        if T < 60:  # padded with the last pose
            np.testing.assert_allclose(x[i, T:], np.broadcast_to(ref[-1], x[i, T:].shape), atol=1e-6)
    assert (clips.lengths < 60).any(), "the fixture should include a short clip"
    x2, _ = clips.windows(60, mode="eval")
    np.testing.assert_array_equal(x, x2)
    xz, _ = clips.windows(60, root="xz")
    np.testing.assert_allclose(xz[:, 0, 0, [0, 2]], 0.0, atol=1e-6)
    assert (xz[:, 0, 0, 1] > 0.5).all()  # hips height kept


def test_random_windows_in_range_and_seeded(cache):
    clips = load_bandai(root=FIX)
    a, _ = clips.windows(60, mode="random", rng=3)
    b, _ = clips.windows(60, mode="random", rng=3)
    np.testing.assert_array_equal(a, b)
    starts = np.stack([clips.window_starts(60, "random", rng=k) for k in range(50)])
    room = np.maximum(clips.lengths - 60, 0)
    assert (starts >= 0).all() and (starts <= room).all()
    long = room > 5
    assert (starts[:, long].std(0) > 0).all()  # they do move
    with pytest.raises(ValueError, match="mode"):
        clips.windows(60, mode="middle")


def test_canonical_windows_face_plus_z_and_keep_bones(cache):
    clips = load_bandai(root=FIX)
    skel = clips.skeleton
    x, _ = clips.windows(60, canonical=True)
    raw, _ = clips.windows(60)
    for i in range(len(x)):
        assert abs(facing_angle(x[i, 0], skel)) < 1e-4
        for p, c in skel.bones():
            np.testing.assert_allclose(
                np.linalg.norm(x[i, :, c] - x[i, :, p], axis=-1),
                np.linalg.norm(raw[i, :, c] - raw[i, :, p], axis=-1),
                atol=1e-5,
            )


def test_cache_reused_and_invalidated(cache, tmp_path):
    src = tmp_path / "src"
    shutil.copytree(FIX, src)
    a = load_bandai(root=src)
    files = list((cache / "bandai-namco-2").glob("parsed-*.npz"))
    assert len(files) == 1 and a.cache_file == str(files[0])
    b = load_bandai(root=src)
    for p, q in zip(a.positions, b.positions):
        np.testing.assert_array_equal(p, q)
    # editing a source file changes the key: a new cache entry, with the new content
    f = sorted((src / "data").glob("*.bvh"))[0]
    text = f.read_text()
    f.write_text(text.replace("Frame Time:\t0.0333333", "Frame Time:\t0.0166667"))
    c = load_bandai(root=src)
    assert c.cache_file != a.cache_file
    n_src = int(c.source_frames[0])
    assert c.positions[0].shape[0] == (n_src - 1) // 3 + 1  # now a 60 fps source: every third frame


def test_packed_archive_is_unpacked_once(cache, tmp_path):
    arc = tmp_path / "mini.tar.xz"
    with tarfile.open(arc, "w:xz") as tf:
        tf.add(FIX, arcname="Bandai-Namco-Research-Motiondataset-2")
    a = load_bandai(root=arc)
    b = load_bandai(root=FIX)
    assert a.names == b.names
    for p, q in zip(a.positions, b.positions):
        np.testing.assert_array_equal(p, q)
    base = cache / "bandai-namco-2"
    assert len(list(base.glob("src-*"))) == 1 and not list(base.glob(".unpack-*"))
    load_bandai(root=tmp_path)  # a folder holding the archive
    assert len(list(base.glob("src-*"))) == 1


def test_broken_archive_leaves_nothing_half_done(cache, tmp_path):
    arc = tmp_path / "mini.tar.xz"
    with tarfile.open(arc, "w:xz") as tf:
        tf.add(FIX, arcname="Bandai-Namco-Research-Motiondataset-2")
    data = arc.read_bytes()
    arc.write_bytes(data[: len(data) // 2])  # as if the download was cut
    with pytest.raises(ValueError, match="mini.tar.xz: cannot unpack"):
        load_bandai(root=arc)
    base = cache / "bandai-namco-2"
    assert not list(base.glob("src-*")) and not list(base.glob(".unpack-*"))


def test_bad_file_raise_or_skip_and_report(cache, tmp_path):
    src = tmp_path / "src"
    shutil.copytree(FIX, src)
    bad = sorted((src / "data").glob("*.bvh"))[1]
    lines = bad.read_text().splitlines()
    lines[-1] = lines[-1] + " 7.0"
    bad.write_text("\n".join(lines) + "\n")
    (src / "data" / "dataset-2_walk_active_999.json").write_text(json.dumps({"content": 0, "style": 0}))
    with pytest.raises(ValueError, match=bad.name):
        load_bandai(root=src)
    with pytest.warns(UserWarning, match="skipped 2 file"):
        clips = load_bandai(root=src, on_error="skip")
    assert len(clips) == 4 and bad.stem not in clips.names
    reasons = dict(clips.skipped)
    assert "expected 132 values" in reasons[bad.name] and "line" in reasons[bad.name]
    assert "without a .bvh" in reasons["dataset-2_walk_active_999.json"]
    with pytest.warns(UserWarning, match="skipped 2 file"):
        again = load_bandai(root=src, on_error="skip")  # from the cache: still reported
    assert again.skipped == clips.skipped


def test_make_split_deterministic_and_stratified():
    rng = np.random.default_rng(0)
    names = [f"c{i:04d}" for i in range(700)]
    contents = rng.integers(0, 10, 700)
    styles = rng.integers(0, 7, 700)
    a = make_split(names, contents, styles)
    b = make_split(list(reversed(names)), contents[::-1], styles[::-1])
    assert a == b
    assert set(a["train"]).isdisjoint(a["test"]) and len(a["train"]) + len(a["test"]) == 700
    test = set(a["test"])
    for c in range(10):
        for s in range(7):
            cell = [n for n, cc, ss in zip(names, contents, styles) if cc == c and ss == s]
            k = sum(n in test for n in cell)
            assert k == max(int(round(0.2 * len(cell))), 1 if len(cell) >= 2 else 0)


def test_committed_split_file_shape():
    d = json.loads(SPLIT_FILE.read_text())
    assert d["num_train"] == len(d["train"]) and d["num_test"] == len(d["test"])
    assert len(d["train"]) + len(d["test"]) == 2902
    assert set(d["train"]).isdisjoint(d["test"])


@pytest.mark.slow
def test_real_dataset_counts_and_split(shared_data):
    clips = load_dataset("bandai-namco-2", split="all", root=shared_data / "bandai-namco-2")
    assert len(clips) == 2902 and not clips.skipped
    assert int(clips.source_frames.sum()) == 384931
    assert clips.source_frames.min() == 19 and clips.source_frames.max() == 466
    counts = clips.class_counts()
    assert len(counts) == 10 and min(counts.values()) >= 175 and max(counts.values()) <= 444
    # the committed split is what make_split gives on the real data
    d = json.loads(SPLIT_FILE.read_text())
    sp = make_split(clips.names, clips.labels, clips.styles, d["test_fraction"], d["seed"])
    assert sp["train"] == d["train"] and sp["test"] == d["test"]
    tr = load_dataset("bandai-namco-2", split="train", root=shared_data / "bandai-namco-2")
    te = load_dataset("bandai-namco-2", split="test", root=shared_data / "bandai-namco-2")
    assert len(tr) + len(te) == 2902 and set(tr.names).isdisjoint(te.names)
    # every (action, style) cell has clips on both sides
    cells_tr = set(zip(tr.labels.tolist(), tr.styles.tolist()))
    cells_te = set(zip(te.labels.tolist(), te.styles.tolist()))
    assert cells_tr == cells_te and len(cells_te) == 70
    x, y = te.windows(60)
    assert x.shape == (len(te), 60, 21, 3) and np.isfinite(x).all()
    head_over_hips = x[:, :, te.skeleton.index("Head"), 1] - x[:, :, 0, 1]
    assert 0.4 < np.median(head_over_hips) < 0.8  # metres, Y up


def test_unknown_names_and_options():
    with pytest.raises(ValueError, match="dataset"):
        load_dataset("nope")
    with pytest.raises(ValueError, match="split"):
        load_dataset("bandai-namco-2", split="val", root=FIX)
    with pytest.raises(ValueError, match="on_error"):
        load_dataset("bandai-namco-2", root=FIX, on_error="ignore")
    with pytest.raises(ValueError, match="skeleton"):
        get_skeleton("smpl-25")
