"""BVH reader / writer: closed-form FK, real Bandai clips, bad input, fuzzing, round trips."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from flowkit_motion.data import get_skeleton, parse_bvh, read_bvh, write_bvh
from flowkit_motion.data.kinematics import forward_kinematics

FIX = Path(__file__).resolve().parents[1] / "fixtures" / "bandai-mini"
CLIPS = sorted((FIX / "data").glob("*.bvh"))


def _two_joint(
    channels_root="Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    child_channels="Zrotation Xrotation Yrotation",
    rows=("1 2 3 0 0 90 0 0 0",),
):
    n_root = len(channels_root.split())
    n_child = len(child_channels.split())
    return (
        "HIERARCHY\nROOT a\n{\n  OFFSET 0 0 0\n"
        f"  CHANNELS {n_root} {channels_root}\n"
        "  JOINT b\n  {\n    OFFSET 0 0 10\n"
        f"    CHANNELS {n_child} {child_channels}\n"
        "    End Site\n    {\n      OFFSET 0 5 0\n    }\n  }\n}\n"
        f"MOTION\nFrames: {len(rows)}\nFrame Time: 0.05\n" + "\n".join(rows) + "\n"
    )


def test_closed_form_fk():
    # root at (1, 2, 3) turned 90 deg about Y: the child's +Z offset of 10 points along +X
    m = parse_bvh(_two_joint(), scale=1.0)
    np.testing.assert_allclose(m.positions[0, 0], [1, 2, 3], atol=1e-12)
    np.testing.assert_allclose(m.positions[0, 1], [11, 2, 3], atol=1e-12)
    assert m.fps == 20.0 and m.joint_names == ["a", "b"] and m.parents.tolist() == [-1, 0]
    # End Site as a joint: child has identity rotation, so +Y 5 from b
    m2 = parse_bvh(_two_joint(), scale=1.0, include_end_sites=True)
    np.testing.assert_allclose(m2.positions[0, 2], [11, 7, 3], atol=1e-12)
    assert m2.joint_names[2] == "b_end"
    # scale applies to every length
    m3 = parse_bvh(_two_joint(), scale=0.01)
    np.testing.assert_allclose(m3.positions[0, 1], [0.11, 0.02, 0.03], atol=1e-12)


@pytest.mark.parametrize("order", ["ZXY", "XYZ", "YZX", "ZYX"])
def test_channel_orders_match_scipy_intrinsic(order):
    rng = np.random.default_rng(0)
    ang = rng.uniform(-170, 170, size=(5, 3))
    chans = " ".join(f"{a}rotation" for a in order)
    rows = [f"0 0 0 {a[0]} {a[1]} {a[2]} 0 0 0" for a in ang]
    m = parse_bvh(_two_joint(channels_root="Xposition Yposition Zposition " + chans, rows=rows), scale=1.0)
    ref = Rotation.from_euler(order, ang, degrees=True).as_matrix()  # uppercase = intrinsic
    np.testing.assert_allclose(m.local_rotations()[:, 0], ref, atol=1e-12)
    np.testing.assert_allclose(m.positions[:, 1], ref @ np.array([0, 0, 10.0]), atol=1e-10)


def test_position_channels_on_child_replace_offset():
    text = _two_joint(
        child_channels="Xposition Yposition Zposition Zrotation Xrotation Yrotation", rows=("0 0 0 0 0 0 4 5 6 0 0 0",)
    )
    m = parse_bvh(text, scale=1.0)
    np.testing.assert_allclose(m.positions[0, 1], [4, 5, 6])
    # a subset: only Yposition replaces the offset's y, x and z stay from OFFSET (0, 0, 10)
    text = _two_joint(child_channels="Yposition Zrotation", rows=("0 0 0 0 0 0 7 0",))
    np.testing.assert_allclose(parse_bvh(text, scale=1.0).positions[0, 1], [0, 7, 10])


def test_real_clip_structure_and_rigid_bones():
    m = read_bvh(CLIPS[0])
    assert m.fps == 30.0
    assert len(m.joint_names) == 22 and m.joint_names[0] == "joint_Root"
    assert all(len(c) == 6 for c in m.channels)
    header_frames = int(re.search(r"Frames:\s*(\d+)", CLIPS[0].read_text()).group(1))
    assert m.positions.shape == (header_frames, 22, 3)
    # FK consistency: every bone's length equals its OFFSET length in every frame
    for j in range(2, 22):
        p = m.parents[j]
        length = np.linalg.norm(m.positions[:, j] - m.positions[:, p], axis=-1)
        np.testing.assert_allclose(length, np.linalg.norm(m.offsets[j]), atol=1e-6)
    # metres, Y up: head well above the toes, feet near the floor
    names = m.joint_names
    assert 1.3 < m.positions[:, names.index("Head"), 1].mean() < 1.9
    assert m.positions[:, names.index("Toes_L"), 1].min() < 0.15


def test_crlf_tabs_and_spaces_give_identical_motion():
    text = CLIPS[-1].read_text()
    ref = parse_bvh(text)
    crlf = text.replace("\n", "\r\n")
    tabs = re.sub(r"[ ]+", "\t", text)
    mixed = text.replace("\t", "    ").replace(" ", "  ")
    for variant in (crlf, tabs, mixed):
        np.testing.assert_array_equal(parse_bvh(variant).positions, ref.positions)


def _small_real() -> str:
    """A real clip cut to 3 frames (fast to parse in fuzzing)."""
    text = CLIPS[-1].read_text()
    head, rest = text.split("MOTION", 1)
    lines = rest.strip().splitlines()
    return head + "MOTION\nFrames: 3\n" + lines[1] + "\n" + "\n".join(lines[2:5]) + "\n"


BAD_CASES = {
    "truncated": lambda t: t[: t.index("MOTION") - 40],
    "frame_count": lambda t: t.replace("Frames: 3", "Frames: 4"),
    "value_count": lambda t: t.rstrip("\n") + " 1.0\n",
    "non_numeric": lambda t: t[: t.rstrip().rfind(" ")] + " abc\n",
    "nan": lambda t: t[: t.rstrip().rfind(" ")] + " nan\n",
    "zero_frames": lambda t: t.split("Frames:")[0] + "Frames: 0\nFrame Time: 0.0333333\n",
    "unknown_channel": lambda t: t.replace("Yrotation", "Wrotation", 1),
    "bad_offset": lambda t: t.replace("OFFSET 0.0 0.0 0.0", "OFFSET 0.0 x 0.0", 1),
    "missing_brace": lambda t: t.replace("}\nMOTION", "\nMOTION"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_input_names_file_and_line(case, tmp_path):
    bad = BAD_CASES[case](_small_real())
    path = tmp_path / f"{case}.bvh"
    path.write_text(bad)
    with pytest.raises(ValueError) as info:
        read_bvh(path, strict=True)  # strict: a frame-count mismatch is refused too
    msg = str(info.value)
    assert str(path) in msg and re.search(r"line \d+", msg), msg
    n_lines = bad.count("\n") + 1
    line = int(re.search(r"line (\d+)", msg).group(1))
    assert 1 <= line <= n_lines


def test_bad_value_line_is_the_right_line(tmp_path):
    text = _small_real()
    lines = text.splitlines()
    lines[-2] = lines[-2].replace(lines[-2].split()[5], "1.2.3", 1)  # second data line of three
    with pytest.raises(ValueError, match=rf"line {len(lines) - 1}: non-numeric"):
        parse_bvh("\n".join(lines) + "\n", source="x.bvh")


_SEED_TEXT = None


def _seed() -> str:
    global _SEED_TEXT
    if _SEED_TEXT is None:
        _SEED_TEXT = _small_real()
    return _SEED_TEXT


_mutation = st.one_of(
    st.tuples(st.just("delete"), st.integers(0, 10**6), st.integers(1, 40)),
    st.tuples(
        st.just("insert"),
        st.integers(0, 10**6),
        st.text(alphabet=" \t\r\n{}-.0123456789eEnaNOFSTJ#", min_size=1, max_size=8),
    ),
    st.tuples(st.just("truncate"), st.integers(0, 10**6), st.just("")),
    st.tuples(
        st.just("token"),
        st.integers(0, 10**6),
        st.sampled_from(
            [
                "nan",
                "inf",
                "-",
                "1e999",
                "{",
                "}",
                "End",
                "JOINT",
                "ROOT",
                "CHANNELS",
                "7",
                "-1",
                "Frames:",
                "MOTION",
                "\x00",
                "é",
            ]
        ),
    ),
    st.tuples(st.just("dupline"), st.integers(0, 10**6), st.just("")),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_mutation, min_size=1, max_size=4))
def test_fuzz_parse_or_value_error(mutations):
    text = _seed()
    for kind, pos, arg in mutations:
        i = pos % (len(text) + 1)
        if kind == "delete":
            text = text[:i] + text[i + arg :]
        elif kind == "insert":
            text = text[:i] + arg + text[i:]
        elif kind == "truncate":
            text = text[:i]
        elif kind == "token":
            toks = text.split(" ")
            k = pos % len(toks)
            toks[k] = arg
            text = " ".join(toks)
        else:
            lines = text.split("\n")
            k = pos % len(lines)
            lines.insert(k, lines[k])
            text = "\n".join(lines)
    try:
        m = parse_bvh(text, source="fuzz.bvh")
    except ValueError as exc:
        assert "fuzz.bvh" in str(exc)
        return
    assert np.isfinite(m.positions).all()
    assert m.positions.shape[0] >= 1


def _check_roundtrip(path: Path, tmp_path: Path) -> float:
    m = read_bvh(path)
    pos = m.positions[:, 1:]
    out = write_bvh(tmp_path / "rt.bvh", pos, "bandai-namco-2", fps=m.fps)
    back = read_bvh(out)
    assert back.joint_names == list(get_skeleton("bandai-namco-2").joint_names)
    assert back.fps == m.fps
    return float(np.abs(back.positions - pos).max())


@pytest.mark.parametrize("clip", CLIPS, ids=[c.stem for c in CLIPS])
def test_roundtrip_fixture_clips_within_1mm(clip, tmp_path):
    assert _check_roundtrip(clip, tmp_path) < 1e-3


@pytest.mark.slow
def test_roundtrip_many_real_clips(shared_data, tmp_path):
    from flowkit_motion.data.bandai import resolve_source

    folder, _ = resolve_source(shared_data / "bandai-namco-2")
    files = sorted((folder / "data").glob("*.bvh"))
    assert len(files) == 2902
    worst = max(_check_roundtrip(f, tmp_path) for f in files[::29])  # 101 clips, every content
    assert worst < 1e-3


def test_writer_on_non_dfs_skeleton_without_rest_pose(tmp_path):
    """SMPL-24 order is not depth-first and has no stored rest pose: frame 0 becomes the rest."""
    skel = get_skeleton("smpl-24")
    rng = np.random.default_rng(1)
    J = skel.num_joints
    par = np.array(skel.parents)
    offsets = rng.normal(size=(J, 3)) * 0.1
    offsets[0] = 0
    T = 12
    rot = Rotation.from_rotvec(rng.normal(size=(T * J, 3)) * 0.6).as_matrix().reshape(T, J, 3, 3)
    trans = np.broadcast_to(offsets, (T, J, 3)).copy()
    trans[:, 0] = rng.normal(size=(T, 3))
    _, pos = forward_kinematics(rot, trans, par)
    out = write_bvh(tmp_path / "smpl.bvh", pos, skel, fps=20)
    back = read_bvh(out)
    idx = [back.joint_names.index(n) for n in skel.joint_names]
    np.testing.assert_allclose(back.positions[:, idx], pos, atol=1e-6)
    assert back.fps == 20.0


def test_writer_rejects_bad_shapes(tmp_path):
    with pytest.raises(ValueError, match="positions"):
        write_bvh(tmp_path / "x.bvh", np.zeros((5, 3, 3)), "bandai-namco-2", fps=20)
    with pytest.raises(ValueError, match="skeleton"):
        write_bvh(tmp_path / "x.bvh", np.zeros((5, 21, 3)), "nope", fps=20)
    with pytest.raises(ValueError, match="fps"):
        write_bvh(tmp_path / "x.bvh", np.zeros((5, 21, 3)), "bandai-namco-2", fps=0)
    assert not list(tmp_path.iterdir())
