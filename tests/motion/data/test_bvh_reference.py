"""The BVH reader against an independent reader + forward kinematics written here on scipy.

The reference parses the text recursively (the product parses iteratively), builds every
local rotation with ``Rotation.from_euler`` (upper-case axes = intrinsic, degrees) and
composes ``Rotation`` objects joint by joint; it shares no code with flowkit_motion.
"""

from __future__ import annotations

import itertools
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import DATA
from scipy.spatial.transform import Rotation

from flowkit_motion.data import parse_bvh, read_bvh

FIX = Path(__file__).resolve().parents[1] / "fixtures" / "bandai-mini"
SAMPLE1 = DATA / "bandai-namco-1-sample" / "data"


def reference_positions(text: str, scale: float = 1.0) -> np.ndarray:
    """(T, J, 3) world positions of every joint (End Sites excluded), computed independently."""
    head, motion = text.split("MOTION", 1)
    toks = head.split()
    joints = []  # (name, parent, offset, channels)

    def joint(i: int, parent: int) -> int:
        name = toks[i + 1]
        assert toks[i + 2] == "{" and toks[i + 3] == "OFFSET"
        offset = np.array([float(v) for v in toks[i + 4 : i + 7]]) * scale
        assert toks[i + 7] == "CHANNELS"
        n = int(toks[i + 8])
        me = len(joints)
        joints.append((name, parent, offset, toks[i + 9 : i + 9 + n]))
        i += 9 + n
        while toks[i] != "}":
            if toks[i] == "End":
                i += 8  # End Site { OFFSET x y z }
            else:
                i = joint(i, me)
        return i + 1

    i = 1
    while i < len(toks):
        i = joint(i, -1)
    rows = [r.split() for r in motion.strip().splitlines()[2:] if r.strip()]
    values = np.array(rows, dtype=float)
    T = values.shape[0]
    glob_rot, glob_pos = [], []
    col = 0
    for _name, parent, offset, chans in joints:
        trans = np.tile(offset, (T, 1))
        axes, angle_cols = "", []
        for c in chans:
            if c.endswith("position"):
                trans[:, "XYZ".index(c[0].upper())] = values[:, col] * scale
            else:
                axes += c[0].upper()
                angle_cols.append(col)
            col += 1
        local = Rotation.from_euler(axes, values[:, angle_cols], degrees=True) if axes else Rotation.identity(T)
        if parent < 0:
            glob_rot.append(local)
            glob_pos.append(trans)
        else:
            glob_rot.append(glob_rot[parent] * local)
            glob_pos.append(glob_pos[parent] + glob_rot[parent].apply(trans))
    return np.stack(glob_pos, axis=1)


def assert_matches_reference(path_or_text, scale: float = 0.01) -> None:
    if isinstance(path_or_text, Path):
        text, got = path_or_text.read_text(), read_bvh(path_or_text, scale=scale).positions
    else:
        text, got = path_or_text, parse_bvh(path_or_text, scale=scale).positions
    ref = reference_positions(text, scale)
    assert got.shape == ref.shape
    err = np.abs(got - ref).max() / max(1.0, np.abs(ref).max())
    assert err <= 1e-9, f"{path_or_text if isinstance(path_or_text, Path) else 'text'}: relative error {err:.2e}"


def _dataset2_files():
    from flowkit_motion.data.bandai import default_root, resolve_source

    folder, _ = resolve_source(default_root())  # the unpacked archive in the cache
    return sorted((folder / "data").glob("*.bvh"))


@pytest.mark.parametrize("clip", sorted(SAMPLE1.glob("*.bvh")), ids=lambda p: p.stem)
def test_every_dataset1_sample_file_matches_reference(clip, shared_data):
    assert_matches_reference(clip)


def test_fixture_files_match_reference():
    for clip in sorted((FIX / "data").glob("*.bvh")):
        assert_matches_reference(clip)


def test_dataset2_sample_of_files_matches_reference(shared_data):
    files = _dataset2_files()
    assert len(files) == 2902
    for clip in files[::97]:  # 30 files across every action and style
        assert_matches_reference(clip)


@pytest.mark.slow
def test_every_dataset2_file_matches_reference(shared_data):
    files = _dataset2_files()
    assert len(files) == 2902
    for clip in files:
        assert_matches_reference(clip)


def _synthetic(root_channels, chain_channels, rng, frames=7, z_offsets=False) -> str:
    """A 4-joint chain plus a side branch, random angles and positions."""
    off = (
        [(0, 0, 0), (0, 10, 2), (3, 0, 9), (0, 0, 7), (-4, 1, 0)]
        if z_offsets
        else [(0, 0, 0), (0, 9, 1), (2, 11, 0), (0, 8, 0), (-5, 2, 1)]
    )
    chans = [root_channels] + list(chain_channels)
    parents = [-1, 0, 1, 2, 1]
    lines = ["HIERARCHY"]
    depth = {0: 0}

    def open_joint(j):
        d = depth[j]
        ind = "  " * d
        lines.append(f"{ind}{'ROOT' if parents[j] < 0 else 'JOINT'} j{j}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}  OFFSET {off[j][0]} {off[j][1]} {off[j][2]}")
        lines.append(f"{ind}  CHANNELS {len(chans[j])} {' '.join(chans[j])}".rstrip())

    def close(j, leaf):
        ind = "  " * depth[j]
        if leaf:
            lines.extend([f"{ind}  End Site", f"{ind}  {{", f"{ind}    OFFSET 0 3 0", f"{ind}  }}"])
        lines.append(f"{ind}}}")

    def emit(j):
        open_joint(j)
        kids = [k for k, p in enumerate(parents) if p == j]
        for k in kids:
            depth[k] = depth[j] + 1
            emit(k)
        close(j, not kids)

    emit(0)
    # joints are emitted depth-first: 0, 1, 2, 3, 4 (4 is 1's second child)
    ncol = sum(len(c) for c in chans)
    vals = []
    for _ in range(frames):
        row = []
        for c in chans:
            for name in c:
                row.append(rng.normal(scale=20.0) if name.endswith("position") else rng.uniform(-180, 180))
        vals.append(" ".join(f"{v:.6f}" for v in row))
    assert all(len(v.split()) == ncol for v in vals)
    return "\n".join(lines) + f"\nMOTION\nFrames: {frames}\nFrame Time: 0.008333\n" + "\n".join(vals) + "\n"


ORDERS = ["".join(p) for p in itertools.permutations("XYZ")]


@pytest.mark.parametrize("order", ORDERS)
def test_synthetic_every_channel_order(order):
    rng = np.random.default_rng(ORDERS.index(order))
    rot = [f"{a}rotation" for a in order]
    # position channels interleaved with rotations on the root, and in another order
    root = ["Zposition", rot[0], "Xposition", rot[1], "Yposition", rot[2]]
    text = _synthetic(root, [rot] * 4, rng)
    assert_matches_reference(text, scale=1.0)


def test_synthetic_positions_on_non_root_joints_and_partial_channels():
    rng = np.random.default_rng(7)
    chain = [
        ["Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation"],  # 6 channels, non-root
        ["Zrotation", "Yrotation", "Xrotation"],  # the 3-channel case
        ["Yposition", "Xrotation"],  # one position and one rotation axis
        [],  # no channels at all
    ]
    text = _synthetic(["Xposition", "Yposition", "Zposition", "Xrotation", "Zrotation", "Yrotation"], chain, rng)
    assert_matches_reference(text, scale=1.0)
    assert_matches_reference(text, scale=0.01)


def test_synthetic_three_channel_joints_and_z_up_rest_pose():
    rng = np.random.default_rng(3)
    rot3 = ["Xrotation", "Yrotation", "Zrotation"]
    # a Z-up skeleton (offsets along +Z) whose root has rotations only
    text = _synthetic(rot3, [rot3] * 4, rng, z_offsets=True)
    assert_matches_reference(text, scale=1.0)


def test_parse_memory_at_most_4x_the_file(tmp_path):
    """Python-level peak allocations while parsing a 10 MB file built from real frames."""
    src = (SAMPLE1 / "dataset-1_walk_normal_001.bvh") if SAMPLE1.is_dir() else sorted((FIX / "data").glob("*.bvh"))[0]
    head, rest = src.read_text().split("MOTION", 1)
    lines = rest.strip().splitlines()
    body = "\n".join(lines[2:]) + "\n"
    reps = int(10e6 // len(body)) + 1
    path = tmp_path / "big.bvh"
    with open(path, "w") as fh:
        fh.write(head + f"MOTION\nFrames: {(len(lines) - 2) * reps}\n{lines[1]}\n" + body * reps)
    size = path.stat().st_size
    tracemalloc.start()
    try:
        m = read_bvh(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert m.num_frames == (len(lines) - 2) * reps
    assert peak <= 4 * size, f"peak {peak / 1e6:.1f} MB for a {size / 1e6:.1f} MB file"
    # the repeated block parses to the same frames as the original
    one = read_bvh(src)
    np.testing.assert_array_equal(m.positions[len(lines) - 2 : 2 * (len(lines) - 2)], one.positions)


def _cut(text: str, keep_rows: int, header_frames: int) -> str:
    head, rest = text.split("MOTION", 1)
    lines = rest.strip().splitlines()
    return head + f"MOTION\nFrames: {header_frames}\n{lines[1]}\n" + "\n".join(lines[2 : 2 + keep_rows]) + "\n"


@pytest.mark.parametrize("header", [12, 5])
def test_frame_count_mismatch_lenient_by_default_strict_on_request(header, tmp_path):
    clip = sorted((FIX / "data").glob("*.bvh"))[0]
    path = tmp_path / "exported.bvh"
    path.write_text(_cut(clip.read_text(), 8, header))
    with pytest.warns(UserWarning) as rec:
        m = read_bvh(path)
    msg = str(rec[0].message)
    assert str(path) in msg and f"header says {header} frames" in msg and "found 8 data lines" in msg
    assert m.num_frames == 8
    np.testing.assert_array_equal(m.positions, read_bvh(clip).positions[:8])
    with pytest.raises(
        ValueError,
        match=rf"{path}: line \d+: frame-count mismatch: header says {header} frames, "
        r"found 8 data lines",
    ):
        read_bvh(path, strict=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_bvh(clip, strict=True)  # a consistent file: no warning, no error


def test_huge_hierarchy_gives_a_short_message(tmp_path):
    """10,000 joints: a message listing them is cut ("... and N more joints")."""
    from flowkit_motion.data.bvh.parse import brief_list

    n = 10_000
    parts = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    for j in range(1, n):
        parts += [f"JOINT j{j}", "{", "OFFSET 0 1 0", "CHANNELS 0"]
    parts += ["}"] * n
    text = "\n".join(parts) + "\nMOTION\nFrames: 1\nFrame Time: 0.1\n0 0 0\n"
    m = parse_bvh(text)
    assert m.num_joints == n
    np.testing.assert_allclose(m.positions[0, -1], [0, (n - 1) * 0.01, 0], atol=1e-9)
    msg = brief_list(m.joint_names, "joints")
    assert len(msg) < 200 and msg.endswith("... and 9,992 more joints")
    bad = text.replace("0 0 0\n", "0 0 x\n")
    with pytest.raises(ValueError) as info:
        parse_bvh(bad, source="big.bvh")
    assert len(str(info.value)) < 200 and "line" in str(info.value)
