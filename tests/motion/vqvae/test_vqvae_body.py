"""The ``output="body"`` decoder: rotations, root path and B-spline frames -> rigid bodies by FK."""

from __future__ import annotations

import numpy as np
import pytest
import test_vqvae
import torch
from scipy.interpolate import BSpline

from flowkit_motion.data.kinematics import positions_to_rotations
from flowkit_motion.vqvae import MotionVQVAE
from flowkit_motion.vqvae.body import (
    BodyLayout,
    body_from_channels,
    bspline_upsample,
    channels_from_rotations,
    contact_movement,
    heading_angle,
    root_rotation_target,
    rotation_6d_to_matrix,
    twist_about,
    yaw_rotation,
)
from flowkit_motion.vqvae.presets import build_vqvae
from flowkit_motion.vqvae.train import load_vqvae, rest_skeleton, save_vqvae, train_vqvae

TINY = test_vqvae.TINY
# the real-data fixtures of the VQ-VAE tests
bandai = test_vqvae.bandai
test_windows = test_vqvae.test_windows


@pytest.fixture(scope="module")
def skeleton(bandai, test_windows) -> dict:
    return rest_skeleton(bandai[0], test_windows)


def _bone_lengths(x: np.ndarray, parents) -> np.ndarray:
    par = np.asarray(parents)
    child = np.nonzero(par >= 0)[0]
    return np.linalg.norm(x[..., child, :] - x[..., par[child], :], axis=-1)


# ---------------------------------------------------------------------------- the maths
def test_6d_rotations_are_rotations_and_heading_inverts_yaw():
    g = torch.Generator().manual_seed(0)
    R = rotation_6d_to_matrix(torch.randn(100, 6, generator=g, dtype=torch.float64))
    eye = torch.eye(3, dtype=torch.float64).expand(100, 3, 3)
    torch.testing.assert_close(R.transpose(-1, -2) @ R, eye)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(100, dtype=torch.float64))
    theta = torch.linspace(-3.1, 3.1, 50, dtype=torch.float64)
    torch.testing.assert_close(heading_angle(yaw_rotation(theta)), theta)
    # a tilt about x after the yaw leaves the twist about y unchanged
    c, s = np.cos(0.4), np.sin(0.4)
    tilt = torch.tensor([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=torch.float64)
    torch.testing.assert_close(heading_angle(yaw_rotation(theta) @ tilt), theta)
    # a rotation about the axis itself has twist sin(angle); a rotation about a
    # perpendicular axis has none
    axis = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    torch.testing.assert_close(twist_about(yaw_rotation(theta), axis), torch.sin(theta))
    assert float(twist_about(tilt, axis).abs()) < 1e-12


def test_bspline_upsample_matches_scipy():
    """The transposed convolution against scipy's B-spline evaluated at the frame centres."""
    g = torch.Generator().manual_seed(1)
    L, f = 9, 4
    c = torch.randn(2, 3, L, generator=g, dtype=torch.float64)
    ours = bspline_upsample(c, f).numpy()
    assert ours.shape == (2, 3, L * f)
    # control point i at time i (in control units), ends extended by repeating the end
    # controls twice; frame t sits at (t + 0.5) / f - 0.5
    knots = np.arange(-2 - 2, L + 2 + 2, dtype=np.float64)  # uniform, 4 + (L + 4) knots
    t = (np.arange(L * f) + 0.5) / f - 0.5
    for b in range(2):
        for ch in range(3):
            padded = np.concatenate([[c[b, ch, 0]] * 2, c[b, ch].numpy(), [c[b, ch, -1]] * 2])
            ref = BSpline(knots, padded, 3, extrapolate=False)(t)
            np.testing.assert_allclose(ours[b, ch], ref, atol=1e-12)
    assert torch.equal(bspline_upsample(c, 1), c)


def test_real_windows_go_through_the_channels_and_back(test_windows, skeleton):
    """IK -> body channels -> FK reproduces real windows: the decoder can represent the data."""
    layout = BodyLayout.from_skeleton(skeleton["parents"], skeleton["rest_offsets"])
    x = test_windows[::50].double().numpy()
    N, T, J = x.shape[:3]
    offsets = layout.offsets.double()
    local = positions_to_rotations(x.reshape(N * T, J, 3), np.array(layout.parents), offsets.numpy())
    ch = channels_from_rotations(local.reshape(N, T, J, 3, 3), x[:, :, layout.root], layout)
    assert ch.shape == (N, T, layout.num_channels)
    pos, rot, _ = body_from_channels(torch.from_numpy(ch), layout, offsets)
    np.testing.assert_allclose(pos.numpy(), x, atol=1e-5)
    np.testing.assert_allclose(rot.numpy(), local.reshape(N, T, J, 3, 3), atol=1e-6)
    # the root-rotation loss's target is the numpy IK's root rotation
    target = root_rotation_target(torch.from_numpy(x), layout).numpy()
    np.testing.assert_allclose(target, local.reshape(N, T, J, 3, 3)[:, :, layout.root], atol=1e-9)


def test_contact_term_counts_only_resting_feet():
    x = torch.zeros(1, 4, 2, 3)
    x[0, :, 1, 1] = 1.0  # joint 1 high above: not watched
    x[0, 3, 0, 0] = 0.2  # the real foot leaves at frame 3
    x_hat = x.clone()
    x_hat[0, 1:, 0, 2] = torch.tensor([0.01, 0.03, 0.06])  # the predicted foot slides
    out = contact_movement(x, x_hat, torch.tensor([True, False]))
    np.testing.assert_allclose(out[0, :, 0].numpy(), [0.01, 0.02, 0.0], atol=1e-7)


# ---------------------------------------------------------------------------- the model
def test_fk_output_keeps_the_rest_bone_lengths(test_windows, skeleton):
    torch.manual_seed(0)
    model = build_vqvae("cpu-quick-body", 21, 60, **TINY, **skeleton)
    model.set_normalization(test_windows)
    model.eval()
    with torch.no_grad():
        body = model.decode_body(model.quantize(model.encode(test_windows[:8]))[0])
    rest = np.linalg.norm(np.asarray(skeleton["rest_offsets"]), axis=-1)[1:]
    lengths = _bone_lengths(body.positions.double().numpy(), skeleton["parents"])
    assert np.abs(lengths - rest).max() < 1e-5
    assert body.rotations.shape == (8, 60, 21, 3, 3)


def test_body_output_needs_a_skeleton_and_names_it(skeleton):
    with pytest.raises(ValueError, match="parents and rest_offsets"):
        MotionVQVAE(num_joints=21, frames=60, output="body", decoder_head="mlp", **TINY)
    with pytest.raises(ValueError, match="decoder_head='mlp'"):
        MotionVQVAE(num_joints=21, frames=60, output="body", **TINY, **skeleton)
    with pytest.raises(ValueError, match="output must be"):
        MotionVQVAE(num_joints=21, frames=60, output="rotations", **TINY)
    with pytest.raises(ValueError, match="output_spacing"):
        MotionVQVAE(num_joints=21, frames=60, output_spacing=3, **TINY)
    with pytest.raises(ValueError, match="root_rotation_weight need output='body'"):
        MotionVQVAE(num_joints=21, frames=60, root_rotation_weight=1.0, **TINY)
    with pytest.raises(ValueError, match="twist_weight / root_rotation_weight need output='body'"):
        MotionVQVAE(num_joints=21, frames=60, twist_weight=0.1, **TINY)
    with pytest.raises(ValueError, match="rest_offsets"):
        MotionVQVAE(
            num_joints=21, frames=60, output="body", decoder_head="mlp", parents=skeleton["parents"],
            rest_offsets=[[0.0, 0.0, 0.0]] * 20, **TINY,
        )  # fmt: skip


def test_200_steps_of_body_training_on_real_data(bandai, test_windows, tmp_path):
    """The body decoder trains end to end; its loss falls and the saved model decodes the same."""
    train = bandai[0].subset(np.arange(0, len(bandai[0]), 4))
    run = tmp_path / "run"
    res = train_vqvae(
        train,
        "cpu-quick-body",
        max_steps=200,
        windows_per_clip=1,
        run_dir=run,
        train_options=dict(progress=False, log_every=20, warmup_steps=10),
        spatial="mlp",
        hidden=64,
        code_dim=32,
        num_codes=128,
    )
    import json

    lines = [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines()]
    rows = [l for l in lines if "loss" in l]
    assert {"velocity", "acceleration", "contact", "twist", "root_rotation"} <= set(rows[-1])
    assert rows[-1]["recon"] < 0.6 * rows[0]["recon"], (rows[0], rows[-1])
    again = load_vqvae(run)
    assert again.output == "body" and again.layout.parents == res.model.layout.parents
    x = test_windows[::40]
    with torch.no_grad():
        np.testing.assert_allclose(again.reconstruct(x).numpy(), res.model.reconstruct(x).numpy(), atol=1e-5)
        lengths = _bone_lengths(again.reconstruct(x).double().numpy(), again.layout.parents)
    rest = np.linalg.norm(again.layout.offsets.double().numpy(), axis=-1)[1:]
    assert np.abs(lengths - rest).max() < 1e-5


def test_positions_decoder_checkpoints_keep_their_meaning(test_windows, tmp_path):
    """A free-position model saved and loaded is the same model (defaults are the old decoder)."""
    torch.manual_seed(3)
    model = build_vqvae("cpu-quick", 21, 60, **TINY)
    model.set_normalization(test_windows)
    assert model.output == "positions" and model.layout is None
    path = save_vqvae(model, tmp_path / "vqvae.pt")
    state = torch.load(path, weights_only=True)
    for key in ("output", "output_spacing", "parents", "rest_offsets", "acceleration_weight"):
        del state["config"][key]  # what a version-2 file holds
    state["version"] = 2
    torch.save(state, path)
    again = load_vqvae(path)
    with torch.no_grad():
        x = test_windows[:4]
        np.testing.assert_array_equal(again.eval().reconstruct(x).numpy(), model.eval().reconstruct(x).numpy())


# ---------------------------------------------------------------------------- BVH export
@pytest.fixture(scope="module")
def decoded(test_windows, skeleton):
    """A body VQ-VAE's decoded positions and rotations of real windows (untrained: any
    twist the head emits, unlike the data's)."""
    torch.manual_seed(4)
    model = build_vqvae("cpu-quick-body", 21, 60, **TINY, **skeleton)
    model.set_normalization(test_windows)
    model.eval()
    with torch.no_grad():
        body = model.decode_body(model.quantize(model.encode(test_windows[:2]))[0])
    return body.positions.double().numpy(), body.rotations.double().numpy(), model.rest_offsets.double().numpy()


def test_bvh_export_writes_the_decoders_own_rotations(decoded, bandai, tmp_path):
    from flowkit_motion.data import read_bvh, write_bvh

    positions, rotations, rest = decoded
    skel = bandai[1].skeleton
    path = write_bvh(tmp_path / "own.bvh", positions[0], skel, fps=20, offsets=rest, rotations=rotations[0])
    back = read_bvh(path)
    np.testing.assert_allclose(back.positions, positions[0], atol=1e-4)
    np.testing.assert_allclose(back.local_rotations(), rotations[0], atol=1e-4)
    # the inverse-kinematics path reproduces the positions with other rotations: the
    # decoder's were not what IK picks, so the check above tells the two apart
    ik = read_bvh(write_bvh(tmp_path / "ik.bvh", positions[0], skel, fps=20, offsets=rest))
    np.testing.assert_allclose(ik.positions, positions[0], atol=1e-4)
    assert np.abs(ik.local_rotations() - rotations[0]).max() > 0.05
    with pytest.raises(ValueError, match="rotations: need offsets"):
        write_bvh(tmp_path / "x.bvh", positions[0], skel, fps=20, rotations=rotations[0])
    with pytest.raises(ValueError, match="rotations: expected"):
        write_bvh(tmp_path / "x.bvh", positions[0], skel, fps=20, offsets=rest, rotations=rotations[0, :10])
    assert not (tmp_path / "x.bvh").exists()


def test_sample_files_carry_the_rotations_to_the_export_command(decoded, bandai, tmp_path, motion_cli):
    import subprocess

    from flowkit_motion.data import load_samples, read_bvh, save_samples

    positions, rotations, rest = decoded
    test = bandai[1]
    path = save_samples(
        tmp_path / "s.npz",
        positions,
        [0, 3],
        test.label_names,
        test.skeleton,
        20,
        rotations=rotations,
        rest_offsets=rest,
    )
    s = load_samples(path)
    np.testing.assert_allclose(s.rotations, rotations, atol=1e-6)
    np.testing.assert_allclose(s.rest_offsets, rest, atol=1e-7)
    out = subprocess.run(
        [*motion_cli, "export-bvh", str(path), "--out", str(tmp_path / "bvh")], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    files = sorted((tmp_path / "bvh").glob("*.bvh"))
    assert len(files) == 2
    for i, f in enumerate(files):
        back = read_bvh(f)
        np.testing.assert_allclose(back.positions, positions[i], atol=1e-4)
        np.testing.assert_allclose(back.local_rotations(), rotations[i], atol=1e-4)
    with pytest.raises(ValueError, match="go together"):
        save_samples(tmp_path / "t.npz", positions, [0, 3], test.label_names, test.skeleton, 20, rotations=rotations)


def test_a_run_on_the_body_decoder_samples_rotations_its_bvh_files_carry(bandai, tmp_path):
    """Both stages train on the body preset, the samples carry the decoder's rotations, and the
    run's BVH export writes them: re-read, the files give the sampled positions."""
    import flowkit_motion
    from flowkit_motion.data import read_bvh

    clips = bandai[0]
    index = [int(np.flatnonzero(clips.labels == c)[k]) for c in range(len(clips.label_names)) for k in range(3)]
    cfg = flowkit_motion.load_config("dsdfm", profile="tiny", overrides=['stage1.preset="cpu-quick-body"'])
    run = tmp_path / "run"
    flowkit_motion.train_run(
        cfg, run, clips=clips.subset(sorted(index)), progress=False, device="cpu", log=lambda m: None
    )
    pipe = flowkit_motion.load(run, device="cpu")
    assert pipe.vqvae.output == "body"
    s = pipe.sample(2, seed=0)
    assert s.rotations.shape == (2, 60, 21, 3, 3)
    rest = np.linalg.norm(s.rest_offsets.astype(np.float64), axis=-1)[1:]
    assert np.abs(_bone_lengths(s.positions.astype(np.float64), clips.skeleton.parents) - rest).max() < 1e-4
    files = pipe.write_bvh(s, tmp_path / "bvh")
    for i, f in enumerate(files):
        back = read_bvh(f)
        np.testing.assert_allclose(back.positions, s.positions[i], atol=1e-4)
        np.testing.assert_allclose(back.local_rotations(), s.rotations[i], atol=1e-4)
