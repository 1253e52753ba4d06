"""Long and controlled takes on the shipped pretrained model (flowkit_motion.method.long).

References: the given clips themselves (a continuation starts on the clip's last pose,
an in-between ends on the end clip's first pose, an edit keeps the clip's joints), the
real data's own frame-to-frame changes (the continuation's velocity jump), and a take's
own inside (seams measured against the frames away from them).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from flowkit_motion.cli import main as cli_main
from flowkit_motion.data import get_skeleton, load_samples, save_samples, write_bvh
from flowkit_motion.data.skeletons import Skeleton
from flowkit_motion.eval import takes
from flowkit_motion.eval.long_report import measure_long_takes
from flowkit_motion.eval.plausibility import foot_joints
from flowkit_motion.eval.shipped import pretrained_evaluators
from flowkit_motion.method.given import joint_groups, joint_indices, parse_clip, read_clip
from flowkit_motion.method.long import generate
from flowkit_motion.method.long_segments import Segment, parse_sequence
from flowkit_motion.method.long_windows import encoder_context
from flowkit_motion.method.packed import load_pretrained
from flowkit_motion.render.requests import MAX_CLIP_BODY_BYTES, BadRequest
from flowkit_motion.render.server import ViewerApp


@pytest.fixture(scope="module")
def pipe():
    torch.set_num_threads(1)
    return load_pretrained("bandai-namco-2", device="cpu")


@pytest.fixture(scope="module")
def walk(pipe):
    """A generated 3-s walk, the clip the controlled takes start from."""
    return pipe.sample(1, label="walk", seed=3).positions[0]


def test_parse_sequence_and_bad_segments_named():
    assert parse_sequence("walk:4,run:3,wave-both-hands:2:elderly") == [
        Segment("walk", 4.0),
        Segment("run", 3.0),
        Segment("wave-both-hands", 2.0, "elderly"),
    ]
    for text, pattern in (("", "no segment"), ("walk", "action:seconds"), ("walk:x", "not a number")):
        with pytest.raises(ValueError, match=pattern):
            parse_sequence(text)
    for text in ("walk:0", "walk:-2", "walk:nan"):
        with pytest.raises(ValueError, match="seconds"):
            parse_sequence(text)


def test_joint_groups_come_from_the_tree():
    skel = get_skeleton("bandai-namco-2")
    g = joint_groups(skel)
    names = {k: [skel.joint_names[j] for j in v] for k, v in g.items()}
    assert names["left-arm"] == ["Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L"]
    assert names["head"] == ["Neck", "Head"] and "Hips" in names["legs"]
    assert set(g["legs"]) | set(g["upper"]) == set(range(skel.num_joints)) and not set(g["legs"]) & set(g["upper"])
    smpl = joint_groups(get_skeleton("smpl-24"))  # a second dataset's tree gives the same groups
    assert len(smpl["left-leg"]) == 4 and len(smpl["arms"]) == 10
    assert joint_indices(skel, "left-leg,Head") == sorted(g["left-leg"] + [4])
    with pytest.raises(ValueError, match="'Tail' is neither"):
        joint_indices(skel, "Tail")
    with pytest.raises(ValueError, match="no joint given"):
        joint_indices(skel, " , ")
    chain = Skeleton("chain", ("a", "b", "c"), (-1, 0, 1), ((0, 1, 2),))
    with pytest.raises(ValueError, match="group 'arms' is empty"):
        joint_indices(chain, "arms")


def test_encoder_context_is_measured_and_bounded(pipe):
    c = encoder_context(pipe)
    assert 0 <= c < pipe.window // 2


def test_sequence_take_has_the_segments_frames_and_no_drift(pipe):
    take = generate(pipe, sequence="walk:4,run:3,wave-both-hands:2", n=2, seed=0)
    x = take.samples.positions
    assert x.shape == (2, 180, 21, 3) and np.isfinite(x).all()
    assert take.transitions == [80, 140]
    names = [pipe.label_names[a] for a in take.frame_actions[[0, 79, 80, 139, 140, 179]]]
    assert names == ["walk", "walk", "run", "run", "wave-both-hands", "wave-both-hands"]
    drift = takes.height_drift(x, foot_joints(pipe.skeleton), pipe.fps, span_s=2.0)
    assert drift["floor"] < 0.03  # the floor is held per take


def test_continuation_starts_on_the_clip_and_continues_its_velocity(pipe, walk):
    take = generate(pipe, seconds=5, start=walk, seed=1)
    x = take.samples.positions[0]
    assert x.shape == (100, 21, 3) and take.fixed[0] and not take.fixed[1:].any()
    assert np.abs(x[0] - walk[-1]).max() < 1e-6
    both = np.concatenate([walk, x[1:]])
    change = np.linalg.norm(np.diff(both, n=2, axis=0), axis=-1).mean(-1)
    inside = change[: len(walk) - 2]  # the given clip's own changes of velocity
    assert change[len(walk) - 2 : len(walk) + 1].max() <= np.percentile(inside, 95) * 1.5


def test_inbetween_starts_and_ends_on_the_given_poses(pipe, walk):
    # the end clip starts 1 m to the side of where the walk stops: a gap a person covers in 4 s
    end = pipe.sample(1, label="run", seed=4).positions[0]
    end = end - end[0, 0] + walk[-1, 0] + np.array([1.0, 0.0, 0.0], dtype=np.float32)
    x = generate(pipe, seconds=4, start=walk, end=end, seed=2).samples.positions[0]
    assert x.shape == (80, 21, 3)
    assert np.abs(x[0] - walk[-1]).max() < 1e-6 and np.abs(x[-1] - end[0]).max() < 1e-6
    steps = takes.step_sizes(np.concatenate([walk, x[1:], end[1:]])[None])[0]
    given = np.concatenate([steps[: len(walk) - 1], steps[-(len(end) - 1) :]])
    assert steps.max() <= 1.5 * given.max()  # it travels to the end pose rather than jumping there
    again = generate(pipe, seconds=4, start=walk, end=end, seed=2, regenerate=True).samples.positions[0]
    assert np.abs(again[0] - walk[-1]).max() < 1e-6 and np.abs(again[-1] - end[0]).max() < 1e-6  # given: never redrawn


def test_edit_keeps_the_kept_joints_near_the_clip_and_redoes_the_rest(pipe, walk):
    keep = joint_indices(pipe.skeleton, "legs")
    x = generate(pipe, edit=walk, keep=keep, seed=5, label="wave-both-hands").samples.positions[0]
    assert x.shape == walk.shape
    mask = np.zeros(walk.shape[:2], dtype=bool)
    mask[:, keep] = True
    kept = takes.constraint_error(x, walk, mask)
    free = takes.constraint_error(x, walk, ~mask)
    assert kept["max"] < 0.02 and free["mean"] > 0.1  # the legs are the clip's, the arms are new
    hips, spine = 0, 1  # the bone joining kept and new joints stays near its length in the clip
    bone = np.linalg.norm(x[:, spine] - x[:, hips], axis=-1)
    assert np.abs(bone - np.linalg.norm(walk[:, spine] - walk[:, hips], axis=-1).mean()).max() < 0.05


def test_bad_requests_are_refused_with_the_argument_named(pipe, walk):
    with pytest.raises(ValueError, match="--sequence: segment fly"):
        generate(pipe, sequence="walk:2,fly:2")
    with pytest.raises(ValueError, match="over the maximum of 10 s"):
        generate(pipe, seconds=11, max_seconds=10)
    with pytest.raises(ValueError, match="--seconds must be > 0"):
        generate(pipe, seconds=0)
    with pytest.raises(ValueError, match="start: clip of shape"):
        generate(pipe, seconds=2, start=np.zeros((10, 24, 3), dtype=np.float32))
    with pytest.raises(ValueError, match="--keep"):
        generate(pipe, edit=walk, keep=[])


def cli_error(capsys, *args: str) -> str:
    code = cli_main(["sample", "--pretrained", "bandai-namco-2", *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    return err[0]


def test_cli_writes_takes_and_refuses_bad_input_writing_nothing(tmp_path, capsys, walk):
    clip = tmp_path / "walk.npz"
    save_samples(clip, walk[None], np.array([0]), ["walk"], get_skeleton("bandai-namco-2"), 20.0)
    out = tmp_path / "take.npz"
    assert (
        cli_main(
            ["sample", "--pretrained", "bandai-namco-2", "--start", str(clip), "--seconds", "2"]
            + ["--out", str(out), "--bvh", str(tmp_path / "bvh"), "--foot-lock"]
        )
        == 0
    )
    got = load_samples(out).positions
    assert got.shape == (1, 40, 21, 3) and np.abs(got[0, 0] - walk[-1]).max() < 1e-6
    assert load_samples(tmp_path / "take.footlock.npz").positions.shape == got.shape
    bvh = sorted((tmp_path / "bvh").glob("*.bvh"))
    assert len(bvh) == 1 and read_clip(bvh[0], get_skeleton("bandai-namco-2"), 20.0).shape == (40, 21, 3)
    other = tmp_path / "smpl.npz"
    save_samples(other, np.zeros((1, 30, 24, 3), np.float32), np.array([0]), ["a"], get_skeleton("smpl-24"), 20.0)
    bad = tmp_path / "bad.npz"
    for args, pattern in (
        (["--sequence", "walk:2,fly:1"], "--sequence: segment fly:1: unknown label 'fly'"),
        (["--seconds", "0"], "--seconds must be > 0"),
        (["--seconds", "-3"], "--seconds must be > 0"),
        (["--start", str(other), "--seconds", "2"], "--start: " + str(other) + " holds skeleton 'smpl-24'"),
        (["--edit", str(clip), "--keep", ","], "--keep: no joint given"),
        (["--seconds", "700"], "over the maximum of 600 s"),
        (["--keep", "legs", "--seconds", "2"], "--keep: applies to --edit"),
    ):
        line = cli_error(capsys, *args, "--out", str(bad))
        assert pattern in line, line
        assert not bad.exists()


@pytest.mark.slow
def test_measure_long_takes_reports_every_number(pipe):
    evaluator, _ = pretrained_evaluators("bandai-namco-2")
    res = measure_long_takes(pipe, evaluator, per_action=1, clips=2, sequence="walk:3,run:3")
    assert res["inbetween_err_max_m"] < 1e-5 and res["edit_kept_err_max_m"] < 1e-5
    assert res["continuation_first_frame_err_m"] < 1e-5 and res["drift_floor_m"] < 0.05
    assert 0 < res["fid_single"] < res["fid_long"] * 10 and 0 <= res["segment_accuracy"] <= 1
    assert res["fid_windows"] == 10 * 10  # ten 3-s windows of a 30-s take per action
    assert all(np.isfinite(v) for v in res.values())


def test_server_draws_long_takes_and_refuses_bad_ones(pipe):
    app = ViewerApp(pipe)
    res = app.sample_json(json.dumps({"n": 1, "seconds": 4, "label": "walk", "seed": 0}).encode())
    assert np.asarray(res["positions"]).shape == (1, 80, 21, 3)
    res = app.sample_json(json.dumps({"n": 2, "sequence": "walk:2,run:2", "seed": 0}).encode())
    assert np.asarray(res["positions"]).shape == (2, 80, 21, 3)
    for body, pattern in (
        ({"n": 1, "seconds": 0}, "seconds: expected 0.1 <= seconds <= 600"),
        ({"n": 1, "sequence": "walk:2,fly:1"}, "segment fly:1: unknown label 'fly'"),
        ({"n": 1, "sequence": "walk:0"}, "sequence: segment 'walk:0'"),
        ({"n": 1, "sequence": "walk:2", "seconds": 3}, "leave seconds and label out"),
    ):
        with pytest.raises(BadRequest, match=pattern):
            app.sample_json(json.dumps(body).encode())


def test_server_continues_and_leads_into_uploaded_clips_and_refuses_bad_ones(pipe, walk, tmp_path):
    text = write_bvh(tmp_path / "walk.bvh", walk, pipe.skeleton, pipe.fps).read_text()
    clip = parse_clip(text, pipe.skeleton, pipe.fps, "start")  # the clip as the server reads it
    assert (
        clip.shape == walk.shape and np.abs(clip - read_clip(tmp_path / "walk.bvh", pipe.skeleton, pipe.fps)).max() == 0
    )
    app = ViewerApp(pipe)
    body = {"n": 1, "seconds": 2, "label": "run", "start": text, "end": text, "seed": 0}
    x = np.asarray(app.sample_json(json.dumps(body).encode())["positions"])
    assert x.shape == (1, 40, 21, 3)
    assert np.abs(x[0, 0] - clip[-1]).max() < 1e-4 and np.abs(x[0, -1] - clip[0]).max() < 1e-4  # JSON rounds to 10 µm
    x = np.asarray(
        app.sample_json(json.dumps({"n": 1, "sequence": "walk:2,run:2", "start": text}).encode())["positions"]
    )
    assert x.shape == (1, 80, 21, 3) and np.abs(x[0, 0] - clip[-1]).max() < 1e-4
    other = text.replace("Head", "Kopf", 1)
    for body, pattern in (
        ({"n": 1, "start": text}, "start: give seconds or sequence"),
        ({"n": 1, "seconds": 2, "end": "HIERARCHY\nROOT"}, "^end: line 2: no MOTION section"),
        ({"n": 1, "seconds": 2, "start": 5}, "start: expected a clip's BVH text, got int"),
        ({"n": 1, "seconds": 2, "start": other}, "start: the clip has 21 joints .* not the model's skeleton"),
        ({"n": 1, "label": "x" * 20000}, "over the limit of 16384 .2097152 with a start or end clip"),
        ({"n": 1, "seconds": 2, "start": " " * MAX_CLIP_BODY_BYTES}, f"over the limit of {MAX_CLIP_BODY_BYTES}$"),
    ):
        with pytest.raises(BadRequest, match=pattern):
            app.sample_json(json.dumps(body).encode())
