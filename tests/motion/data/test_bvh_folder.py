"""Own data: the generic ``bvh-folder`` dataset and ``bandai-namco-1`` on real dataset-1 files."""

from __future__ import annotations

import csv
import json
import re
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import DATA

from flowkit_motion.cli import main
from flowkit_motion.data import get_skeleton, load_dataset, load_samples, read_bvh, save_samples, write_bvh
from flowkit_motion.data.bandai import BANDAI_1
from flowkit_motion.data.cache import cache_dir
from flowkit_motion.data.datasets import dataset_options
from flowkit_motion.data.kinematics import resample_motion
from flowkit_motion.data.split import split_report

SAMPLE = DATA / "bandai-namco-1-sample"
# small real clips (fast to parse): 2 dash, 2 run, respond, bow
PICK = [
    "dataset-1_dash_active_001",
    "dataset-1_dash_normal_001",
    "dataset-1_run_angry_001",
    "dataset-1_run_normal_001",
    "dataset-1_respond_normal_001",
    "dataset-1_bow_normal_001",
]
PATTERN = r"dataset-1_(?P<label>[^_]+)_(?P<style>[^_]+)_\d+$"  # searched in "day2/dataset-1_..." too
FIRST = "dataset-1_bow_normal_001.bvh"  # the first file in sorted order: its skeleton is the dataset's


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("FLOWKIT_CACHE", str(d))
    return d


@pytest.fixture()
def folder(tmp_path, shared_data):
    """Real dataset-1 BVH files copied into a plain folder (one in a sub-folder), no JSON."""
    d = tmp_path / "capture"
    (d / "day2").mkdir(parents=True)
    for i, stem in enumerate(PICK):
        dest = d / ("day2" if i == 0 else "") / f"{stem}.bvh"
        shutil.copy(SAMPLE / "data" / f"{stem}.bvh", dest)
    return d


def _names(folder: Path):
    return sorted(p.relative_to(folder).with_suffix("").as_posix() for p in folder.rglob("*.bvh"))


def test_unlabelled_folder_any_skeleton_positions_match_reader(folder, cache):
    clips = load_dataset("bvh-folder", root=folder)
    assert clips.names == sorted(_names(folder)) and len(clips) == 6
    assert clips.label_names == [] and (clips.labels == -1).all() and clips.class_counts() == {}
    # the skeleton is the file's own: 22 joints including joint_Root, with its offsets
    m = read_bvh(folder / "dataset-1_run_normal_001.bvh")
    assert clips.skeleton.joint_names == tuple(m.joint_names) and clips.skeleton.num_joints == 22
    assert clips.skeleton.parents == tuple(int(p) for p in m.parents)
    np.testing.assert_allclose(clips.skeleton.rest_offsets, m.offsets, atol=1e-12)
    names = clips.skeleton.joint_names
    assert [names[i] for i in clips.skeleton.facing] == ["UpperLeg_R", "UpperLeg_L", "UpperArm_R", "UpperArm_L"]
    i = clips.names.index("dataset-1_run_normal_001")
    np.testing.assert_allclose(clips.positions[i], resample_motion(m, 20.0).positions.astype(np.float32))
    assert clips.fps == 20.0 and clips.source_fps == 30.0 and clips.source_frames[i] == m.num_frames
    x, _ = clips.windows(40)
    assert x.shape == (6, 40, 22, 3)
    # the same files through bandai-namco-1 (joint_Root dropped): the same motion
    b = load_dataset("bandai-namco-1", root=SAMPLE)
    j = b.names.index("dataset-1_run_normal_001")
    np.testing.assert_allclose(clips.positions[i][:, 1:], b.positions[j], atol=1e-6)


def test_sidecar_csv_labels_win(folder, cache):
    rows = [("file", "label", "style")] + [
        (f"{n}.bvh", n.split("_")[1].upper(), n.split("_")[2]) for n in _names(folder)
    ]
    k = next(i for i, r in enumerate(rows) if r[0].startswith("day2/"))
    rows[k] = (rows[k][0].split("/")[-1], rows[k][1], rows[k][2])  # a bare file name for the sub-folder file
    with open(folder / "labels.csv", "w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    with pytest.warns(UserWarning, match="label_pattern .* is not used"):
        clips = load_dataset("bvh-folder", root=folder, label_pattern=PATTERN)
    assert clips.label_names == ["BOW", "DASH", "RESPOND", "RUN"]
    assert clips.class_counts() == {"BOW": 1, "DASH": 2, "RESPOND": 1, "RUN": 2}
    for n, y, s in zip(clips.names, clips.labels, clips.styles):
        assert clips.label_names[y] == n.split("_")[1].upper() and clips.style_names[s] == n.split("_")[2]
    # a file missing from the sidecar is a bad file, named
    kept = [n for n in _names(folder) if not n.startswith("day2/")]
    (folder / "labels.csv").write_text("file,label\n" + "\n".join(f"{n}.bvh,x" for n in kept) + "\n")
    with pytest.raises(
        ValueError, match=r"1 bad file\(s\) of 6.*\n  day2/dataset-1_dash_active_001.bvh: no entry in labels.csv"
    ):
        load_dataset("bvh-folder", root=folder)
    (folder / "labels.csv").write_text("file,label\nx.bvh,a,b,c\n")
    with pytest.raises(ValueError, match=r"labels.csv: line 2: expected 'file,label\[,style\]'"):
        load_dataset("bvh-folder", root=folder)


def test_sidecar_json_labels(folder, cache):
    table = {n: ({"label": n.split("_")[1]} if i % 2 else [n.split("_")[1], "s"]) for i, n in enumerate(_names(folder))}
    (folder / "labels.json").write_text(json.dumps(table))
    clips = load_dataset("bvh-folder", root=folder)
    assert clips.label_names == ["bow", "dash", "respond", "run"]
    assert clips.style_names == ["s"] and sorted(clips.styles.tolist()) == [-1, -1, -1, 0, 0, 0]


def test_label_pattern_and_split(folder, cache):
    clips = load_dataset("bvh-folder", root=folder, label_pattern=PATTERN)
    assert clips.label_names == ["bow", "dash", "respond", "run"]
    assert clips.style_names == ["active", "angry", "normal"]
    for n, y in zip(clips.names, clips.labels):
        assert clips.label_names[y] == n.split("/")[-1].split("_")[1]
    train = load_dataset("bvh-folder", split="train", root=folder, label_pattern=PATTERN)
    test = load_dataset("bvh-folder", split="test", root=folder, label_pattern=PATTERN)
    assert sorted(train.names + test.names) == sorted(clips.names) and not set(train.names) & set(test.names)
    # dash and run have 2 clips each: one on each side; bow and respond are too rare to split
    for action in ("dash", "run"):
        assert action in {train.label_names[y] for y in train.labels}
        assert action in {test.label_names[y] for y in test.labels}
    assert {test.label_names[y] for y in test.labels} == {"dash", "run"}
    with pytest.raises(ValueError, match=r"label_pattern: .* needs a named group \(\?P<label>"):
        load_dataset("bvh-folder", root=folder, label_pattern=r"dataset-1_(\w+)")
    with pytest.raises(ValueError, match="label_pattern: invalid regular expression"):
        load_dataset("bvh-folder", root=folder, label_pattern=r"(?P<label>")
    with pytest.raises(ValueError, match=r"name does not match label_pattern"):
        load_dataset("bvh-folder", root=folder, label_pattern=r"_(?P<label>run)_")


def test_per_file_json_like_bandai(tmp_path, cache, shared_data):
    """The dataset-1 sample's own data/*.json + cfg/ read as a plain BVH folder."""
    d = tmp_path / "copy"
    shutil.copytree(SAMPLE / "cfg", d / "cfg")
    (d / "data").mkdir()
    for stem in PICK:
        for ext in (".bvh", ".json"):
            shutil.copy(SAMPLE / "data" / f"{stem}{ext}", d / "data" / f"{stem}{ext}")
    clips = load_dataset("bvh-folder", root=d / "data")
    assert clips.label_names == ["bow", "dash", "respond", "run"]  # the common "dataset-1_" prefix dropped
    for n, y, s in zip(clips.names, clips.labels, clips.styles):
        assert clips.label_names[y] == n.split("_")[1] and clips.style_names[s] == n.split("_")[2]


def test_another_hierarchy_is_reported_or_skipped(folder, cache):
    # a real clip written back with the 21-joint skeleton (no joint_Root): another hierarchy
    m = read_bvh(folder / "dataset-1_bow_normal_001.bvh")
    write_bvh(folder / "zz_other.bvh", m.positions[:20, 1:], "bandai-namco-2", fps=30)
    with pytest.raises(ValueError) as info:
        load_dataset("bvh-folder", root=folder)
    msg = str(info.value)
    assert f"zz_other.bvh: another hierarchy than {FIRST}: 21 joints, the first file has 22" in msg
    assert "on_error='skip'" in msg
    with pytest.warns(UserWarning, match="skipped 1 file"):
        clips = load_dataset("bvh-folder", root=folder, on_error="skip")
    assert len(clips) == 6 and "zz_other" not in clips.names
    assert clips.skipped[0][0] == "zz_other.bvh"


def test_units_up_axis_and_rate(folder, cache):
    base = load_dataset("bvh-folder", root=folder)
    metres = load_dataset("bvh-folder", root=folder, scale=1.0)
    np.testing.assert_allclose(metres.positions[0], base.positions[0] * 100, rtol=1e-5, atol=1e-4)
    zup = load_dataset("bvh-folder", root=folder, up="z")
    p, q = base.positions[0], zup.positions[0]
    np.testing.assert_array_equal(q[..., 0], p[..., 0])
    np.testing.assert_array_equal(q[..., 1], p[..., 2])
    np.testing.assert_array_equal(q[..., 2], -p[..., 1])
    native = load_dataset("bvh-folder", root=folder, fps=None)
    assert native.fps == 30.0
    m = read_bvh(folder / native.names[1].__add__(".bvh"))
    np.testing.assert_allclose(native.positions[1], m.positions.astype(np.float32))
    with pytest.raises(ValueError, match="up: expected 'y' or 'z'"):
        load_dataset("bvh-folder", root=folder, up="x")


def test_skeleton_travels_with_samples(folder, cache, tmp_path):
    clips = load_dataset("bvh-folder", root=folder)
    skel = clips.skeleton
    assert get_skeleton(skel.to_dict()) == skel and get_skeleton(json.dumps(skel.to_dict())) == skel
    x, y = clips.windows(20)
    path = save_samples(tmp_path / "s.npz", x, y, clips.label_names, skel, clips.fps)
    back = load_samples(path)
    assert back.skeleton == skel
    np.testing.assert_array_equal(back.positions, x)
    # export works on the custom skeleton and reads back as the same hierarchy
    out = write_bvh(tmp_path / "back.bvh", x[0], skel, fps=20)
    assert read_bvh(out).joint_names == list(skel.joint_names)


def test_cache_reused_and_invalidated(folder, cache):
    a = load_dataset("bvh-folder", root=folder)
    assert Path(a.cache_file).is_file() and Path(a.cache_file).is_relative_to(cache)
    b = load_dataset("bvh-folder", root=folder)
    assert b.cache_file == a.cache_file
    for p, q in zip(a.positions, b.positions):
        np.testing.assert_array_equal(p, q)
    victim = folder / "dataset-1_run_angry_001.bvh"
    text = victim.read_text()
    head, rest = text.split("MOTION", 1)
    lines = rest.strip().splitlines()
    victim.write_text(head + "MOTION\n" + "\n".join(lines[: 2 + 30]) + "\n")  # 30 frames, header still says more
    with pytest.warns(
        UserWarning,
        match=rf"{victim.name}: frame-count mismatch: header says {len(lines) - 2} frames, "
        r"found 30 data lines",
    ):
        c = load_dataset("bvh-folder", root=folder)
    assert c.cache_file != a.cache_file
    assert c.source_frames[c.names.index(victim.stem)] == 30
    with pytest.warns(UserWarning, match="frame-count mismatch"):  # the warning is kept with the cache
        load_dataset("bvh-folder", root=folder)
    with pytest.raises(ValueError, match=rf"{victim.name}: line \d+: frame-count mismatch"):
        load_dataset("bvh-folder", root=folder, strict=True)


def test_cache_folder_order(tmp_path, monkeypatch):
    monkeypatch.delenv("FLOWKIT_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "flowkit" and cache_dir().is_dir()
    monkeypatch.setenv("FLOWKIT_CACHE", str(tmp_path / "own"))
    assert cache_dir() == tmp_path / "own"
    monkeypatch.delenv("FLOWKIT_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/path")  # the XDG spec: ignore relative values
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir() == tmp_path / "home" / ".cache" / "flowkit"


def test_bad_roots(tmp_path, cache):
    with pytest.raises(ValueError, match="root: a bvh-folder dataset needs the folder"):
        load_dataset("bvh-folder")
    with pytest.raises(FileNotFoundError, match="is not a folder"):
        load_dataset("bvh-folder", root=tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match=r"holds no \.bvh files"):
        load_dataset("bvh-folder", root=tmp_path / "empty")


# ------------------------------------------------------------------------ bandai-namco-1


def test_bandai1_sample_labels_root_motion_and_rate(cache, shared_data):
    clips = load_dataset("bandai-namco-1", root=SAMPLE)
    assert len(clips) == 22 and clips.skeleton.name == "bandai-namco-2" and clips.fps == 20.0
    assert not any(n.startswith("dataset-1_") for n in clips.label_names + clips.style_names)
    assert len(clips.label_names) == 17 and len(clips.style_names) == 15
    for name, y, s in zip(clips.names, clips.labels, clips.styles):
        _, content, style, _ = name.split("_")
        assert clips.label_names[y] == content and clips.style_names[s] == style
    for stem in ("dataset-1_dash_normal_001", "dataset-1_run_normal_001"):
        m = read_bvh(SAMPLE / "data" / f"{stem}.bvh")
        assert np.abs(m.positions[:, 0] - m.positions[0, 0]).max() > 0.5  # joint_Root itself travels
        x20 = clips.positions[clips.names.index(stem)]
        # 20 fps frame 2k is 30 fps frame 3k: the composed world positions, joint_Root dropped
        np.testing.assert_allclose(x20[::2], m.positions[::3, 1:][: len(x20[::2])].astype(np.float32), atol=1e-5)
        travel = np.linalg.norm(x20[-1, 0, [0, 2]] - x20[0, 0, [0, 2]])
        assert travel > 1.0, f"{stem}: Hips should carry the root motion, moved {travel:.2f} m"


def test_bandai1_committed_split(cache, shared_data):
    d = json.loads(BANDAI_1.split_file.read_text())
    clips = load_dataset("bandai-namco-1", root=SAMPLE)
    rep = split_report(clips.names, clips.labels, clips.label_names, None, d["test_fraction"], d["seed"])
    assert d["train"] == rep["train"] and d["test"] == rep["test"] and d["too_rare"] == rep["too_rare"]
    train = load_dataset("bandai-namco-1", split="train", root=SAMPLE)
    test = load_dataset("bandai-namco-1", split="test", root=SAMPLE)
    assert len(train) + len(test) == 22 and not set(train.names) & set(test.names)
    counts = clips.class_counts()
    for action, n in counts.items():
        tr, te = train.class_counts()[action], test.class_counts()[action]
        if n >= 2:
            assert tr >= 1 and te >= 1, action
        elif n == 1:
            assert (tr, te) == (1, 0) and action in d["too_rare"]
    assert set(d["too_rare"]) == {a for a, n in counts.items() if n == 1}


def test_data_split_command_reproduces_the_committed_file(tmp_path, cache, shared_data, capsys):
    out = tmp_path / "split.json"
    assert main(["data", "split", "bandai-namco-1", "--root", str(SAMPLE), "--out", str(out)]) == 0
    assert json.loads(out.read_text()) == json.loads(BANDAI_1.split_file.read_text())
    assert "too rare to split" in capsys.readouterr().out


# ------------------------------------------------------------------------ CLI and config


def test_data_info_on_a_plain_folder(folder, cache, capsys):
    assert main(["data", "info", str(folder), "--label-pattern", PATTERN]) == 0
    out = capsys.readouterr().out
    assert f"dataset bvh-folder ({folder})" in out and "joints: 22" in out
    assert "labels from: label_pattern" in out and "splits: train 4, test 2" in out
    assert re.search(r"dash\s+2", out) and "too rare to split (1 clip, train only): bow, respond" in out
    assert main(["data", "info", str(folder), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["dataset"] == "bvh-folder" and info["clips"] == 6 and info["labels_from"] == "none"


def test_data_info_strict_and_bad_options(folder, cache, capsys):
    victim = folder / "dataset-1_bow_normal_001.bvh"
    victim.write_text(victim.read_text().rstrip("\n").rsplit("\n", 3)[0] + "\n")  # drop 3 frames
    assert main(["data", "info", str(folder)]) == 0
    assert "warning: " in capsys.readouterr().out
    assert main(["data", "info", str(folder), "--strict"]) == 2
    err = capsys.readouterr().err
    assert "frame-count mismatch" in err and victim.name in err
    assert main(["data", "info", "bandai-namco-1", "--label-pattern", "x"]) == 2
    assert "--label-pattern: applies to dataset 'bvh-folder' only" in capsys.readouterr().err


def test_bandai1_sample_folder_is_recognised(cache, shared_data, capsys):
    assert main(["data", "info", str(SAMPLE)]) == 0
    out = capsys.readouterr().out
    assert "dataset bandai-namco-1" in out and "clips: 22" in out and "splits: train 18, test 4" in out


def test_config_keys_map_onto_loader_options(folder):
    from flowkit_motion.method.config import ConfigError, load_config

    cfg = load_config(
        "dsdfm",
        profile="tiny",
        data="bvh-folder",
        overrides=[
            f"data.root={json.dumps(str(folder))}",
            f"data.label_pattern={json.dumps(PATTERN)}",
            'data.up="z"',
            "data.scale=1",
            'data.on_error="skip"',
        ],
    )
    assert dataset_options(cfg["data"]) == dict(label_pattern=PATTERN, scale=1.0, up="z", on_error="skip")
    with pytest.raises(ConfigError, match="data.up"):
        load_config("dsdfm", overrides=['data.up="x"'])
    with pytest.raises(ValueError, match="data.label_pattern: applies to bvh-folder"):
        dataset_options({"name": "bandai-namco-2", "label_pattern": "x"})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert dataset_options({"name": "bandai-namco-2", "root": ""}) == {}


_CMU = [  # (name, parent) of the CMU mocap skeleton as its BVH conversions write it: 31 joints
    ("Hips", None),
    ("LHipJoint", "Hips"),
    ("LeftUpLeg", "LHipJoint"),
    ("LeftLeg", "LeftUpLeg"),
    ("LeftFoot", "LeftLeg"),
    ("LeftToeBase", "LeftFoot"),
    ("RHipJoint", "Hips"),
    ("RightUpLeg", "RHipJoint"),
    ("RightLeg", "RightUpLeg"),
    ("RightFoot", "RightLeg"),
    ("RightToeBase", "RightFoot"),
    ("LowerBack", "Hips"),
    ("Spine", "LowerBack"),
    ("Spine1", "Spine"),
    ("Neck", "Spine1"),
    ("Neck1", "Neck"),
    ("Head", "Neck1"),
    ("LeftShoulder", "Spine1"),
    ("LeftArm", "LeftShoulder"),
    ("LeftForeArm", "LeftArm"),
    ("LeftHand", "LeftForeArm"),
    ("LeftFingerBase", "LeftHand"),
    ("LeftHandIndex1", "LeftFingerBase"),
    ("LThumb", "LeftHand"),
    ("RightShoulder", "Spine1"),
    ("RightArm", "RightShoulder"),
    ("RightForeArm", "RightArm"),
    ("RightHand", "RightForeArm"),
    ("RightFingerBase", "RightHand"),
    ("RightHandIndex1", "RightFingerBase"),
    ("RThumb", "RightHand"),
]


def _cmu_text(frames: int, rng) -> str:
    kids = {n: [c for c, p in _CMU if p == n] for n, _ in _CMU}
    lines = ["HIERARCHY"]

    def emit(n, d):
        ind = "  " * d
        lines.extend(
            [
                f"{ind}{'ROOT' if d == 0 else 'JOINT'} {n}",
                f"{ind}{{",
                f"{ind}  OFFSET {rng.uniform(-3, 3):.4f} {rng.uniform(-3, 3):.4f} {rng.uniform(2, 9):.4f}",
                f"{ind}  CHANNELS "
                + ("6 Xposition Yposition Zposition " if d == 0 else "3 ")
                + "Zrotation Yrotation Xrotation",
            ]
        )
        for c in kids[n]:
            emit(c, d + 1)
        if not kids[n]:
            lines.extend([f"{ind}  End Site", f"{ind}  {{", f"{ind}    OFFSET 0 0 1", f"{ind}  }}"])
        lines.append(f"{ind}}}")

    emit("Hips", 0)
    rows = [
        " ".join(f"{v:.4f}" for v in np.concatenate([rng.normal(size=3) * 10, rng.uniform(-30, 30, 93)]))
        for _ in range(frames)
    ]
    return "\n".join(lines) + f"\nMOTION\nFrames: {frames}\nFrame Time: 0.00833333\n" + "\n".join(rows) + "\n"


def test_cmu_style_31_joints_120_fps_z_up(tmp_path, cache):
    """Another skeleton, rate and up axis than Bandai's (CMU-style names, 3-channel joints)."""
    rng = np.random.default_rng(0)
    d = tmp_path / "cmu"
    (d / "subject02").mkdir(parents=True)
    for i, name in enumerate(["subject02/02_01_walk", "subject02/02_05_dance", "07_01_walk"]):
        (d / f"{name}.bvh").write_text(_cmu_text(61 + 12 * i, rng))  # offsets differ per file: same hierarchy
    clips = load_dataset("bvh-folder", root=d, up="z", label_pattern=r"\d+_\d+_(?P<label>[a-z]+)$")
    assert clips.skeleton.num_joints == 31 and clips.label_names == ["dance", "walk"]
    names = clips.skeleton.joint_names
    assert [names[i] for i in clips.skeleton.facing] == ["RightUpLeg", "LeftUpLeg", "RightArm", "LeftArm"]
    assert clips.fps == 20.0 and clips.source_fps == 120.0
    assert clips.names == ["07_01_walk", "subject02/02_01_walk", "subject02/02_05_dance"]
    m = read_bvh(d / "07_01_walk.bvh")
    assert clips.source_frames[0] == m.num_frames == 85 and clips.lengths[0] == 15  # 84 / 6 + 1
    ref = resample_motion(m, 20.0).positions
    np.testing.assert_allclose(clips.positions[0][..., 1], ref[..., 2], rtol=1e-6, atol=1e-6)  # Z-up -> Y-up
    x, _ = clips.windows(10, canonical=True)
    assert x.shape == (3, 10, 31, 3) and np.isfinite(x).all()
