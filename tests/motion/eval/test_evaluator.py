"""Motion evaluators: the pretrained HumanAct12 checkpoint, files, preprocessing, training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from flowkit_motion.data import MotionSamples, get_skeleton
from flowkit_motion.eval import ActionRecognizer, MotionEvaluator, load_humanact12_evaluator
from flowkit_motion.eval.evaluator import HUMANACT12_FILE
from flowkit_motion.eval.train import _fold_standardisation


def gru_numpy(x: np.ndarray, state: dict, layers: int = 2) -> np.ndarray:
    """PyTorch's GRU equations (gates r, z, n), zero initial state, written out in numpy."""
    sig = lambda v: 1 / (1 + np.exp(-v))  # noqa: E731
    seq = x.astype(np.float64)  # (B, T, F)
    for layer in range(layers):
        w_ih, w_hh = (state[f"recurrent.weight_{k}_l{layer}"].double().numpy() for k in ("ih", "hh"))
        b_ih, b_hh = (state[f"recurrent.bias_{k}_l{layer}"].double().numpy() for k in ("ih", "hh"))
        H = w_hh.shape[1]
        h = np.zeros((seq.shape[0], H))
        outs = []
        for t in range(seq.shape[1]):
            gi = seq[:, t] @ w_ih.T + b_ih
            gh = h @ w_hh.T + b_hh
            r = sig(gi[:, :H] + gh[:, :H])
            z = sig(gi[:, H : 2 * H] + gh[:, H : 2 * H])
            n = np.tanh(gi[:, 2 * H :] + r * gh[:, 2 * H :])
            h = (1 - z) * n + z * h
            outs.append(h)
        seq = np.stack(outs, 1)
    return np.tanh(seq[:, -1] @ state["linear1.weight"].double().numpy().T + state["linear1.bias"].double().numpy())


def humanml3d_as_smpl24(shared_data) -> np.ndarray:
    """The real HumanML3D clip (170, 22, 3) as SMPL-24 joints (hands = wrists), 60-frame windows."""
    j = np.load(shared_data / "humanml3d-sample" / "new_joints" / "012314.npy").astype(np.float32)
    j24 = np.concatenate([j, j[:, 20:22]], axis=1)
    return np.stack([j24[s : s + 60] for s in (0, 50, 110)])


@pytest.fixture(scope="module")
def humanact12(shared_data) -> MotionEvaluator:
    return load_humanact12_evaluator(shared_data / "action2motion-evaluator" / HUMANACT12_FILE)


def test_pretrained_state_dict_matches_the_checkpoint_exactly(humanact12, shared_data):
    ckpt = torch.load(shared_data / "action2motion-evaluator" / HUMANACT12_FILE, map_location="cpu", weights_only=True)
    ours = humanact12.model.state_dict()
    assert {k: tuple(v.shape) for k, v in ours.items()} == {k: tuple(v.shape) for k, v in ckpt["model"].items()}
    assert all(torch.equal(ours[k], ckpt["model"][k]) for k in ours)
    assert humanact12.num_classes == 12 and humanact12.num_joints == 24 and humanact12.feature_dim == 30


def test_pretrained_features_match_numpy_gru_on_real_motion(humanact12, shared_data):
    x = humanml3d_as_smpl24(shared_data)
    f = humanact12.features(x)
    ref = gru_numpy(humanact12.prepare(x).numpy(), humanact12.model.state_dict())
    assert f.shape == (3, 30)
    np.testing.assert_allclose(f.numpy(), ref, atol=2e-5)


def test_pretrained_outputs_are_sane_deterministic_and_input_dependent(humanact12, shared_data):
    x = humanml3d_as_smpl24(shared_data)
    f1, logits = humanact12.features_and_logits(x)
    assert torch.equal(f1, humanact12.features(x))  # zero initial state: same motion, same features
    assert logits.shape == (3, 12) and bool(torch.isfinite(logits).all())
    assert float(f1.abs().max()) < 1 and float(f1.std()) > 0.05  # tanh features, not all saturated or constant
    still = np.repeat(x[:, :1], 60, axis=1)  # the first pose held: no motion
    assert float((humanact12.features(still) - f1).norm(dim=1).min()) > 0.1
    assert not torch.allclose(logits[0], logits[2])
    # Action2Motion draws h0 ~ N(0, I) per call: its features of the same motion differ run to run
    inp = humanact12.prepare(x)
    with torch.no_grad():
        rnd = [
            torch.tanh(humanact12.model.linear1(humanact12.model.recurrent(inp, torch.randn(2, 3, 128))[0][:, -1]))
            for _ in range(2)
        ]
    assert float((rnd[0] - rnd[1]).abs().max()) > 1e-3


def test_preprocessing_ignores_root_offset_and_heading():
    torch.manual_seed(0)
    sk = get_skeleton("bandai-namco-2")
    ev = MotionEvaluator(
        ActionRecognizer(sk.num_joints * 3, 10),
        name="t",
        skeleton=sk.name,
        fps=20,
        length=60,
        label_names=[str(i) for i in range(10)],
        preprocess="facing-z,root-xyz",
    )
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, 60, sk.num_joints, 3)).astype(np.float32)
    th = 1.1
    rot = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]], dtype=np.float32)
    moved = x @ rot.T + np.array([3.0, 0.5, -2.0], dtype=np.float32)
    np.testing.assert_allclose(ev.features(moved).numpy(), ev.features(x).numpy(), atol=1e-5)
    torch.testing.assert_close(
        ev.prepare(ev.prepare(x).view(2, 60, -1, 3)), ev.prepare(x), atol=1e-5, rtol=0
    )  # idempotent


def test_fold_standardisation_is_exact():
    torch.manual_seed(1)
    net = ActionRecognizer(9, 4)
    x = torch.randn(5, 8, 9) * 3 + 1
    mean, std = torch.randn(9), torch.rand(9) + 0.5
    want = net((x - mean) / std)
    _fold_standardisation(net, mean, std)
    torch.testing.assert_close(net(x), want, rtol=1e-4, atol=1e-5)


def test_save_load_roundtrip_and_tamper_detection(tmp_path):
    torch.manual_seed(2)
    sk = get_skeleton("bandai-namco-2")
    ev = MotionEvaluator(
        ActionRecognizer(63, 10),
        name="bandai-namco-2",
        skeleton=sk.name,
        fps=20,
        length=60,
        label_names=[f"a{i}" for i in range(10)],
        preprocess="facing-z,root-xyz",
        meta={"data": {"dataset": "bandai-namco-2", "preprocess_version": 1}, "test_accuracy": 0.5},
    )
    path = ev.save(tmp_path / "ev.pt")
    back = MotionEvaluator.load(path)
    x = np.random.default_rng(0).normal(size=(3, 60, 21, 3)).astype(np.float32)
    assert torch.equal(back.features(x), ev.features(x))
    assert back.checksum == ev.checksum and back.meta["data"]["preprocess_version"] == 1
    d = torch.load(path, weights_only=True)
    d["state_dict"]["linear2.bias"] += 1.0
    torch.save(d, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="checksum mismatch"):
        MotionEvaluator.load(tmp_path / "bad.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.pt: not a readable evaluator file"):
        MotionEvaluator.load(tmp_path / "junk.pt")


def test_bad_motions_are_refused(humanact12):
    ok = np.zeros((2, 60, 24, 3), np.float32)
    with pytest.raises(ValueError, match="have 21 joints but the humanact12 evaluator expects 24"):
        humanact12.features(np.zeros((2, 60, 21, 3), np.float32))
    with pytest.raises(ValueError, match="have 59 frames .* expects exactly 60"):
        humanact12.features(ok[:, :59])
    bad = ok.copy()
    bad[1, 3, 2, 0] = np.nan
    with pytest.raises(ValueError, match="NaN or inf in 1 motion.*index 1"):
        humanact12.features(bad)
    sk = get_skeleton("smpl-24")
    s = MotionSamples(positions=ok, labels=np.array([-1, -1]), label_names=[], skeleton=sk, fps=30.0)
    with pytest.raises(ValueError, match="30 fps but the humanact12 evaluator needs 20 fps"):
        humanact12.check_samples(s)
    s = MotionSamples(
        positions=ok, labels=np.array([0, -1]), label_names=list(humanact12.label_names), skeleton=sk, fps=20.0
    )
    with pytest.raises(ValueError, match="1 of 2 motions have no label"):
        humanact12.check_samples(s)


@pytest.mark.slow
def test_trained_bandai_evaluator_is_accurate_on_real_test_clips(shared_data, tmp_path):
    from flowkit_motion.eval import train_evaluator

    ev, report = train_evaluator("bandai-namco-2")
    assert report["test_clips"] > 500 and report["train_clips"] > 2000
    assert report["test_accuracy"] >= 0.90
    back = MotionEvaluator.load(ev.save(tmp_path / "bn2.pt"))
    assert back.meta["data"]["split_sha256"] and back.meta["test_accuracy"] == report["test_accuracy"]
