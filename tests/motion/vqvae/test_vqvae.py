"""Stage-1 motion VQ-VAE: quantiser maths, shapes on real windows, losses, training, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from flowkit_motion.vqvae import MotionVQVAE, VectorQuantizer, mpjpe, vqvae_objective
from flowkit_motion.vqvae.presets import PRESETS, build_vqvae, get_preset
from flowkit_motion.vqvae.train import evaluate_reconstruction, load_vqvae, save_vqvae, train_vqvae

TINY = dict(d_model=16, layers=1, heads=2, hidden=32, num_codes=32, code_dim=16)


@pytest.fixture(scope="module")
def bandai(shared_data):
    from flowkit_motion.data import load_dataset

    return load_dataset("bandai-namco-2", split="train"), load_dataset("bandai-namco-2", split="test")


@pytest.fixture(scope="module")
def test_windows(bandai) -> torch.Tensor:
    x, _ = bandai[1].windows(60, mode="eval")
    return torch.from_numpy(x)


# ---------------------------------------------------------------------------- quantiser
def test_nearest_code_matches_brute_force():
    g = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    vq = VectorQuantizer(num_codes=50, code_dim=7, init_from_data=False)
    z = torch.randn(300, 7, generator=g)
    expected = torch.cdist(z, vq.codebook).argmin(1)
    assert torch.equal(vq.nearest(z), expected)
    vq.eval()
    zq, codes, stats = vq(z.reshape(3, 100, 7))
    assert torch.equal(codes.reshape(-1), expected)
    # z + sg(c - z) equals c up to float rounding
    assert torch.allclose(zq.reshape(-1, 7), vq.codebook[expected], atol=1e-6)
    assert stats.used_codes == int(expected.unique().numel())


def test_ema_with_zero_decay_is_a_kmeans_step():
    # decay 0: each used code becomes the centroid of its assigned vectors (closed form)
    g = torch.Generator().manual_seed(1)
    a = torch.randn(40, 2, generator=g) * 0.1 + torch.tensor([3.0, 0.0])
    b = torch.randn(60, 2, generator=g) * 0.1 + torch.tensor([-3.0, 0.0])
    vq = VectorQuantizer(num_codes=2, code_dim=2, decay=0.0, reset_dead=False, init_from_data=False, eps=0.0)
    vq.codebook.copy_(torch.tensor([[1.0, 1.0], [-1.0, -1.0]]))
    vq.train()
    vq(torch.cat([a, b])[None])
    assert torch.allclose(vq.codebook[0], a.mean(0), atol=1e-6)
    assert torch.allclose(vq.codebook[1], b.mean(0), atol=1e-6)
    assert vq.ema_count.tolist() == [40.0, 60.0]


def test_ema_update_matches_hand_computed_moving_averages():
    d, eps = 0.9, 1e-5
    vq = VectorQuantizer(num_codes=3, code_dim=2, decay=d, reset_dead=False, init_from_data=False, eps=eps)
    init = torch.tensor([[0.0, 0.0], [5.0, 5.0], [-5.0, 5.0]])
    vq.codebook.copy_(init)
    vq.ema_sum.copy_(init)
    z = torch.tensor([[0.2, 0.0], [0.0, 0.4], [4.0, 6.0]])
    vq.train()
    vq(z[None])
    count = d * 1.0 + (1 - d) * torch.tensor([2.0, 1.0, 0.0])
    sums = d * init + (1 - d) * torch.stack([z[:2].sum(0), z[2], torch.zeros(2)])
    n = count.sum()
    smoothed = (count + eps) / (n + 3 * eps) * n
    assert torch.allclose(vq.ema_count, count)
    assert torch.allclose(vq.codebook, sums / smoothed[:, None], atol=1e-6)


def test_dead_codes_are_reset_to_batch_vectors_in_training_only():
    vq = VectorQuantizer(num_codes=4, code_dim=3, decay=0.5, reset_dead=True, reset_threshold=1.0, init_from_data=False)
    vq.codebook.copy_(torch.tensor([[0.0, 0, 0], [100.0, 0, 0], [0, 100.0, 0], [0, 0, 100.0]]))
    vq.ema_sum.copy_(vq.codebook)
    z = torch.randn(64, 3, generator=torch.Generator().manual_seed(2)) * 0.1
    vq.eval()
    before = vq.codebook.clone()
    _, _, stats = vq(z[None])
    assert stats.reset_codes == 0 and torch.equal(vq.codebook, before)
    vq.train()
    _, codes, stats = vq(z[None])
    assert stats.reset_codes == 3  # codes 1-3 got no assignment: 0.5 * 1 < 1
    for row in vq.codebook[1:]:
        assert torch.isclose(z, row[None]).all(1).any(), "a reset code must be an encoder output"
    assert vq.usage()["dead_codes"] == 0.0  # reset codes get one batch of credit
    assert codes.unique().numel() >= 2  # the batch is re-assigned to the reset codes


def test_codebook_is_initialised_from_the_first_batch():
    vq = VectorQuantizer(num_codes=8, code_dim=4, init_from_data=True)
    z = torch.randn(100, 4, generator=torch.Generator().manual_seed(3))
    vq.train()
    vq(z[None])
    # with EMA on, one update blends counts; with decay 0.99 the codes stay near data rows
    dist = torch.cdist(vq.codebook, z).min(1).values
    assert bool(vq.initialised) and float(dist.max()) < 0.5


def test_straight_through_gradients_and_codebook_gradient():
    torch.manual_seed(4)
    vq = VectorQuantizer(num_codes=5, code_dim=3, ema=False, reset_dead=False, init_from_data=False)
    z = torch.randn(2, 6, 3, requires_grad=True)
    w = torch.randn(2, 6, 3)
    zq, codes, stats = vq(z)
    (zq * w).sum().backward(retain_graph=True)
    assert torch.allclose(z.grad, w)  # identity Jacobian through the quantiser
    assert vq.codebook.grad is None  # the decoder path does not move the codebook
    z.grad = None
    stats.commit_loss.backward(retain_graph=True)
    expected = 2 * (z.detach() - vq.codebook.detach()[codes]) / z.numel()
    assert torch.allclose(z.grad, expected, atol=1e-6)
    assert vq.codebook.grad is None
    stats.codebook_loss.backward()
    flat_z, flat_c = z.detach().reshape(-1, 3), codes.reshape(-1)
    grad = torch.zeros(5, 3).index_add_(0, flat_c, 2 * (vq.codebook.detach()[flat_c] - flat_z) / z.numel())
    assert torch.allclose(vq.codebook.grad, grad, atol=1e-6)


def test_usage_perplexity_of_uniform_counts_is_the_codebook_size():
    vq = VectorQuantizer(num_codes=16, code_dim=2)
    vq.ema_count.fill_(3.0)
    u = vq.usage()
    assert u["perplexity"] == pytest.approx(16.0, rel=1e-5)
    assert u["used_codes"] == 16 and u["dead_codes"] == 0
    vq.ema_count[:4] = 0.0
    assert vq.usage()["dead_codes"] == 4


# ---------------------------------------------------------------------------- model on real windows
def test_shapes_and_round_trips_on_real_windows(test_windows, tmp_path):
    torch.manual_seed(0)
    x = test_windows[:6]
    model = build_vqvae("cpu-quick", num_joints=x.shape[2], frames=60)
    model.set_normalization(test_windows)
    w = test_windows.numpy()
    feats = w - w[:, :, :1]  # root-relative joints, the root (joint 0) itself kept
    feats[:, :, 0] = w[:, :, 0]
    flat = feats.reshape(-1, x.shape[2], 3)
    assert np.allclose(model.pos_mean.numpy(), flat.mean(0), atol=1e-5)
    assert np.allclose(model.pos_std.numpy(), np.maximum(flat.std(0, ddof=1), 1e-3), rtol=1e-4)
    model.eval()
    z = model.encode(x)
    assert z.shape == (6, 15, 64)
    zq, codes, stats = model.quantize(z)
    assert zq.shape == z.shape and codes.shape == (6, 15) and codes.dtype == torch.long
    x_hat = model.decode(zq)
    assert x_hat.shape == x.shape and torch.isfinite(x_hat).all()
    assert torch.allclose(model.decode_codes(codes), x_hat, atol=1e-5)
    x_hat2, out = model(x)
    assert torch.allclose(x_hat2, x_hat, atol=1e-5) and torch.isfinite(out.loss)
    path = save_vqvae(model, tmp_path / "vq.pt", preset="cpu-quick")
    again = load_vqvae(path)
    assert torch.allclose(again.reconstruct(x), model.reconstruct(x), atol=1e-6)


@pytest.mark.parametrize("pool,head", [("mean", "transformer"), ("cls", "mlp")])
def test_other_encoder_and_decoder_variants(test_windows, pool, head):
    model = MotionVQVAE(
        num_joints=test_windows.shape[2], frames=60, pool=pool, decoder_head=head, decoder_layers=1, **TINY
    )
    x = test_windows[:3]
    x_hat, out = model(x)
    out.loss.backward()
    assert x_hat.shape == x.shape
    assert model.joint_in.weight.grad is not None and model.joint_in.weight.grad.abs().sum() > 0


@pytest.mark.parametrize("temporal,gru_steps", [("gru", 60), ("gru-latent", 15), ("conv", None)])
def test_temporal_models(test_windows, temporal, gru_steps):
    """The paper's GRU runs over the 60 frames, "gru-latent" over the 15 latents, "conv" has no GRU."""
    model = MotionVQVAE(num_joints=test_windows.shape[2], frames=60, temporal=temporal, **TINY)
    seen = []
    for m in model.modules():
        if isinstance(m, torch.nn.GRU):
            m.register_forward_hook(lambda mod, inp, out: seen.append(inp[0].shape[1]))
    x = test_windows[:3]
    x_hat, out = model(x)
    out.loss.backward()
    assert seen == ([] if gru_steps is None else [gru_steps, gru_steps])  # encoder, decoder
    assert x_hat.shape == x.shape and model.encode(x).shape[1] == 15
    assert all(p.grad is not None for p in model.enc_temporal.parameters())
    counts = model.num_parameters()
    assert counts["total"] == sum(p.numel() for p in model.parameters()) + model.quantizer.codebook.numel()


def test_mlp_frame_encoder_matches_a_hand_computed_reference(test_windows):
    """spatial="mlp": each frame's normalised root-relative coordinates -> GELU(Linear(J*3, hidden))."""
    torch.manual_seed(0)
    model = MotionVQVAE(num_joints=21, frames=60, temporal="conv", spatial="mlp", **TINY)
    model.set_normalization(test_windows)
    assert not hasattr(model, "joint_in") and not hasattr(model, "spatial")
    seen = []
    model.frame_proj.register_forward_hook(lambda mod, inp, out: seen.append(inp[0].detach()))
    x = test_windows[:3]
    x_hat, out = model(x)
    w = x.numpy().astype(np.float64)
    feats = w - w[:, :, :1]
    feats[:, :, 0] = w[:, :, 0]
    norm = (feats - model.pos_mean.numpy()) / model.pos_std.numpy()
    pre = norm.reshape(3 * 60, 21 * 3) @ model.frame_in.weight.detach().numpy().T.astype(np.float64)
    pre = pre + model.frame_in.bias.detach().numpy()
    ref = 0.5 * pre * (1.0 + np.vectorize(__import__("math").erf)(pre / np.sqrt(2.0)))  # exact GELU
    assert np.allclose(seen[0].numpy(), ref, atol=1e-4)
    out.loss.backward()
    assert model.frame_in.weight.grad.abs().sum() > 0 and x_hat.shape == x.shape
    counts = model.num_parameters()
    assert counts["total"] == sum(p.numel() for p in model.parameters()) + model.quantizer.codebook.numel()
    fast = build_vqvae("cpu-quick", 21, 60, spatial="mlp")
    assert sum(p.numel() for p in fast.frame_in.parameters()) == 21 * 3 * 128 + 128  # Linear(J * 3, hidden)


def test_checkpoints_from_before_the_spatial_option_load_as_transformer(test_windows, tmp_path):
    """A file without ``spatial`` in its config (all files written before it) is a joint-Transformer model."""
    torch.manual_seed(0)
    model = build_vqvae("cpu-quick", 21, 60, spatial="transformer").eval()
    model.set_normalization(test_windows)
    state = torch.load(save_vqvae(model, tmp_path / "new.pt"), weights_only=True)
    assert "spatial.encoder.layers.0.self_attn.in_proj_weight" in state["state_dict"]
    config = {k: v for k, v in state["config"].items() if k != "spatial"}
    torch.save({**state, "config": config}, tmp_path / "old.pt")
    old = load_vqvae(tmp_path / "old.pt")
    x = test_windows[:2]
    assert old.spatial_encoder == "transformer"
    assert torch.allclose(old.reconstruct(x), model.reconstruct(x), atol=1e-6)


def test_conv_temporal_stack_sees_27_frames():
    """Dilations 1, 3, 9 with kernel 3: an output frame depends on inputs within 13 frames."""
    from flowkit_motion.vqvae.blocks import DilatedResidualStack

    stack = DilatedResidualStack(4, depth=3)
    h = torch.zeros(1, 4, 60, requires_grad=True)
    stack(h)[0, :, 30].sum().backward()
    touched = torch.nonzero(h.grad.abs().sum(1)[0]).flatten()
    assert touched.min() == 30 - 13 and touched.max() == 30 + 13


def test_version_1_checkpoints_still_load(test_windows, tmp_path):
    """Files written before the temporal option named the GRUs enc_gru / dec_gru (version 1)."""
    torch.manual_seed(0)
    model = MotionVQVAE(num_joints=21, frames=60, temporal="gru", **TINY).eval()
    model.set_normalization(test_windows)
    path = save_vqvae(model, tmp_path / "v2.pt")
    state = torch.load(path, weights_only=True)
    old = {
        "enc_temporal.gru.": "enc_gru.",
        "enc_temporal.proj.": "enc_gru_proj.",
        "dec_temporal.gru.": "dec_gru.",
        "dec_temporal.proj.": "dec_gru_proj.",
    }
    renamed = {}
    for k, v in state["state_dict"].items():
        p = next((p for p in old if k.startswith(p)), None)
        renamed[k if p is None else old[p] + k[len(p) :]] = v
    assert "enc_gru_proj.weight" in renamed and "dec_gru.weight_ih_l0" in renamed
    config = {k: v for k, v in state["config"].items() if k not in ("temporal", "conv_depth")}
    torch.save({**state, "version": 1, "config": config, "state_dict": renamed}, tmp_path / "v1.pt")
    x = test_windows[:2]
    assert torch.allclose(load_vqvae(tmp_path / "v1.pt").reconstruct(x), model.reconstruct(x), atol=1e-6)
    torch.save({**state, "version": 99}, tmp_path / "v99.pt")
    with pytest.raises(ValueError, match="newer flowkit_motion"):
        load_vqvae(tmp_path / "v99.pt")


def test_loss_terms_follow_eq3(test_windows):
    torch.manual_seed(1)
    x = test_windows[:4]
    model = MotionVQVAE(num_joints=21, frames=60, beta=0.25, **TINY)
    model.set_normalization(test_windows)
    model.eval()
    with torch.no_grad():
        x_hat, out = model(x)
    err = np.linalg.norm((x_hat - x).detach().numpy(), axis=-1)  # per-joint Euclidean, not squared
    assert float(out.recon) == pytest.approx(err.mean() / float(model.pos_scale), rel=1e-5)
    assert float(out.mpjpe_m) == pytest.approx(err.mean(), rel=1e-5)
    assert float(out.loss) == pytest.approx(float(out.recon) + 0.25 * float(out.commit), rel=1e-5)
    summed = MotionVQVAE(num_joints=21, frames=60, beta=0.25, reduction="sum", **TINY)
    summed.load_state_dict(model.state_dict())
    summed.eval()
    with torch.no_grad():
        _, out_s = summed(x)
    assert float(out_s.recon) == pytest.approx(float(out.recon) * 60 * 21, rel=1e-4)
    assert float(out_s.commit) == pytest.approx(float(out.commit) * 15 * 16, rel=1e-4)


def test_root_relative_recon_space(test_windows):
    torch.manual_seed(2)
    x = test_windows[:3]
    model = MotionVQVAE(num_joints=21, frames=60, recon_space="root_relative", **TINY)
    model.set_normalization(test_windows)
    model.eval()
    with torch.no_grad():
        x_hat, out = model(x)
    a, b = x_hat.numpy(), x.numpy()
    ra, rb = a - a[:, :, :1], b - b[:, :, :1]
    ra[:, :, 0], rb[:, :, 0] = a[:, :, 0], b[:, :, 0]  # the root keeps its own position error
    expected = np.linalg.norm(ra - rb, axis=-1).mean() / float(model.pos_scale)
    assert float(out.recon) == pytest.approx(expected, rel=1e-5)
    with pytest.raises(ValueError, match="recon_space"):
        MotionVQVAE(num_joints=21, frames=60, recon_space="root_relative", root_relative=False, **TINY)


def test_gradient_codebook_mode_adds_the_codebook_term(test_windows):
    model = MotionVQVAE(num_joints=21, frames=60, ema=False, **TINY)
    model.eval()
    _, out = model(test_windows[:2])
    terms = float(out.recon.detach()) + float(out.codebook) + model.beta * float(out.commit.detach())
    assert float(out.loss.detach()) == pytest.approx(terms, rel=1e-5)
    out.loss.backward()
    assert model.quantizer.codebook.grad is not None


def test_mpjpe_root_alignment():
    x = torch.zeros(2, 4, 3, 3)
    y = x.clone()
    y[..., 0] += 0.5  # a pure translation of every joint
    y[1, :, 2, 1] += 1.0  # plus one joint off by 1 in window 1
    assert torch.allclose(mpjpe(y, x, root_align=False), torch.tensor([0.5, (2 * 0.5 + 5**0.5 / 2) / 3]))
    assert torch.allclose(mpjpe(y, x), torch.tensor([0.0, 1.0 / 3]))


def test_objective_accepts_tensor_or_pair_and_reports_metrics(test_windows):
    model = MotionVQVAE(num_joints=21, frames=60, **TINY)
    model.eval()
    torch.manual_seed(0)
    a = vqvae_objective(model, test_windows[:2])
    b = vqvae_objective(model, (test_windows[:2], torch.zeros(2, dtype=torch.long)))
    assert float(a.loss.detach()) == pytest.approx(float(b.loss.detach()))
    assert {"recon", "commit", "mpjpe_mm", "perplexity", "used_codes"} <= set(a.metrics)
    with pytest.raises(ValueError, match="batch"):
        vqvae_objective(model, "windows")


# ---------------------------------------------------------------------------- profiles
def test_profiles_and_parameter_counts():
    assert set(PRESETS) == {"paper", "cpu-quick", "cpu-quick-body"}
    paper = build_vqvae("paper", num_joints=21, frames=60)
    assert len(paper.spatial.encoder.layers) == 4
    assert paper.spatial.encoder.layers[0].self_attn.num_heads == 8
    assert tuple(paper.quantizer.codebook.shape) == (512, 512)
    assert get_preset("paper").batch_size == 128 and get_preset("paper").lr_decay == 0.98
    for m in (paper, build_vqvae("cpu-quick", 21, 60)):
        counts = m.num_parameters()
        trainable = sum(p.numel() for p in m.parameters())
        assert counts["total"] == trainable + (m.quantizer.codebook.numel() if m.quantizer.ema else 0)
    assert build_vqvae("cpu-quick", 21, 60, code_dim=32).code_dim == 32
    with pytest.raises(ValueError, match="preset"):
        build_vqvae("gpu-fast", 21, 60)
    with pytest.raises(TypeError, match="codebook_size"):
        build_vqvae("paper", 21, 60, codebook_size=3)


# ---------------------------------------------------------------------------- bad input
def test_bad_input_names_the_argument():
    model = MotionVQVAE(num_joints=21, frames=60, **TINY)
    with pytest.raises(ValueError, match="x has 20 joints"):
        model.encode(torch.zeros(1, 60, 20, 3))
    with pytest.raises(ValueError, match="x must have shape"):
        model.encode(torch.zeros(60, 21, 3))
    bad = torch.zeros(1, 60, 21, 3)
    bad[0, 3, 4, 1] = float("nan")
    with pytest.raises(ValueError, match="x contains 1 NaN"):
        model(bad)
    with pytest.raises(ValueError, match="downsample"):
        model.encode(torch.zeros(1, 58, 21, 3))
    with pytest.raises(ValueError, match="zq"):
        model.decode(torch.zeros(1, 15, 7))
    with pytest.raises(ValueError, match="codes"):
        model.decode_codes(torch.full((1, 15), 99, dtype=torch.long))
    with pytest.raises(ValueError, match="downsample"):
        MotionVQVAE(num_joints=21, frames=60, downsample=3)
    with pytest.raises(ValueError, match="heads"):
        MotionVQVAE(num_joints=21, frames=60, d_model=30, heads=4)
    with pytest.raises(ValueError, match="temporal must be"):
        MotionVQVAE(num_joints=21, frames=60, temporal="lstm")
    with pytest.raises(ValueError, match="spatial must be"):
        MotionVQVAE(num_joints=21, frames=60, spatial="gcn")
    with pytest.raises(ValueError, match="windows"):
        model.set_normalization(np.zeros((3, 60, 19, 3)))


def test_train_vqvae_rejects_bad_data(tmp_path):
    with pytest.raises(ValueError, match="data must have shape"):
        train_vqvae(np.zeros((4, 60, 21)), "cpu-quick", max_steps=1)
    with pytest.raises(ValueError, match="data has windows of 30 frames"):
        train_vqvae(np.zeros((4, 30, 21, 3), dtype=np.float32), "cpu-quick", max_steps=1)
    with pytest.raises(ValueError, match="path"):
        load_vqvae(tmp_path)


# ---------------------------------------------------------------------------- training
def test_stage1_training_is_reproducible_from_its_seed(bandai):
    # a fresh train_vqvae call with the same seed must give the same VQ-VAE tensor for
    # tensor: the window pool, the initialisation, the codebook and the batch order all
    # come from the seed, so stage-1 numbers compare across runs and commits
    train = bandai[0].subset(np.arange(0, len(bandai[0]), 20))

    def trained(seed):
        res = train_vqvae(
            train, "cpu-quick", max_steps=8, seed=seed, train_options=dict(progress=False, warmup_steps=2), **TINY
        )
        return res.model.state_dict()

    first, again, other = trained(0), trained(0), trained(1)
    assert first.keys() == again.keys()
    assert all(torch.equal(first[k], again[k]) for k in first)
    assert not all(torch.equal(first[k], other[k]) for k in first)


@pytest.mark.slow
def test_short_real_training_lowers_the_loss(bandai, tmp_path):
    train, test = bandai
    small = dict(d_model=16, layers=1, heads=2, hidden=64, code_dim=32, num_codes=128)
    torch.manual_seed(0)
    before_model = build_vqvae("cpu-quick", 21, 60, **small)
    x_test = torch.from_numpy(test.windows(60, mode="eval")[0][::3])  # 193 held-out windows
    res = train_vqvae(
        train,
        "cpu-quick",
        test=x_test,
        run_dir=tmp_path / "run",
        max_steps=100,
        windows_per_clip=1,
        train_options=dict(progress=False, log_every=10, warmup_steps=5, lr=3e-3),
        **small,
    )
    before_model.set_normalization(
        torch.from_numpy(train.windows(60, mode="random", rng=np.random.default_rng([0, 0]))[0])
    )
    before_eval = evaluate_reconstruction(before_model, x_test)
    before, before_raw = before_eval["mpjpe_mm"], before_eval["mpjpe_raw_mm"]
    after, after_raw = res.metrics["test_mpjpe_mm"], res.metrics["test_mpjpe_raw_mm"]
    assert res.metrics["steps"] == 100
    # held-out error falls both after root alignment and on the positions as given
    assert after < 0.9 * before, (before, after)
    assert after_raw < 0.9 * before_raw, (before_raw, after_raw)
    import json

    lines = [json.loads(l) for l in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    losses = [l["loss"] for l in lines if "loss" in l]
    assert losses[-1] < 0.8 * losses[0], losses
    assert (tmp_path / "run" / "vqvae.pt").is_file()
    again = load_vqvae(tmp_path / "run")
    assert evaluate_reconstruction(again, x_test)["mpjpe_mm"] == pytest.approx(after, rel=1e-5)


def test_velocity_term_matches_numpy(test_windows):
    """The velocity term against a numpy computation on real windows; off by default."""
    x = test_windows[:3]
    outs = {}
    for name, opts in {"plain": {}, "weighted": dict(velocity_weight=0.5)}.items():
        torch.manual_seed(2)  # same weights, so the same reconstruction
        model = MotionVQVAE(num_joints=21, frames=60, recon_space="root_relative", **TINY, **opts)
        model.set_normalization(test_windows)
        model.eval()
        with torch.no_grad():
            outs[name] = model(x)
    (x_hat, plain), (x_hat_w, weighted) = outs["plain"], outs["weighted"]
    assert torch.equal(x_hat, x_hat_w)
    assert plain.velocity is None
    a, b = x_hat.numpy(), x.numpy()
    fa, fb = a - a[:, :, :1], b - b[:, :, :1]
    fa[:, :, 0], fb[:, :, 0] = a[:, :, 0], b[:, :, 0]
    scale = float(model.pos_scale)
    recon = np.linalg.norm(fa - fb, axis=-1).mean() / scale
    vel = np.linalg.norm(np.diff(fa, axis=1) - np.diff(fb, axis=1), axis=-1).mean() / scale
    assert torch.equal(plain.recon, weighted.recon)
    assert float(weighted.recon) == pytest.approx(recon, rel=1e-5)
    assert float(weighted.velocity) == pytest.approx(vel, rel=1e-5)
    vq = float(plain.loss - plain.recon)
    assert float(weighted.loss) == pytest.approx(recon + 0.5 * vel + vq, rel=1e-5)
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match="velocity_weight"):
            MotionVQVAE(num_joints=21, frames=60, velocity_weight=bad, **TINY)
