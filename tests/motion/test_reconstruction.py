"""The Reconstruction row: real test windows through a reconstruction, scored like the Real row."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from flowkit_motion.data import MotionSamples, load_dataset
from flowkit_motion.eval import ActionRecognizer, MotionEvaluator, evaluate_samples, to_markdown

N = 200


@pytest.fixture(scope="module")
def test_clips(shared_data):
    return load_dataset("bandai-namco-2", split="test")


@pytest.fixture(scope="module")
def evaluator(test_clips) -> MotionEvaluator:
    torch.manual_seed(0)
    return MotionEvaluator(ActionRecognizer(63, 10), name="bandai-namco-2", skeleton="bandai-namco-2", fps=20.0,
                           length=60, label_names=test_clips.label_names, preprocess="facing-z,root-xyz")


@pytest.fixture(scope="module")
def samples(test_clips) -> MotionSamples:
    x, y = test_clips.windows(60, mode="random", rng=7)
    idx = np.concatenate([np.flatnonzero(y == c)[:20] for c in range(10)])
    return MotionSamples(positions=x[idx], labels=y[idx], label_names=list(test_clips.label_names),
                         skeleton=test_clips.skeleton, fps=20.0)


def _eval(samples, evaluator, **kw):
    return evaluate_samples(samples, "bandai-namco-2", n=N, repeats=2, windows_per_clip=1, kid_subsets=10,
                            evaluator=evaluator, **kw)


def test_identity_reconstruction_reproduces_the_real_row_and_noise_degrades_it(samples, evaluator):
    plain = _eval(samples, evaluator)
    same = _eval(samples, evaluator, reconstruct=lambda x: x, reconstruct_note="identity")
    assert list(same["rows"]) == ["Real", "Reconstruction", "Generated"]
    assert same["rows"]["Reconstruction"] == same["rows"]["Real"]  # same windows, same random draws
    assert same["rows"]["Real"] == plain["rows"]["Real"] and same["rows"]["Generated"] == plain["rows"]["Generated"]
    assert "Reconstruction: the Real row's test windows through identity" in same["notes"]
    rng = np.random.default_rng(0)
    noisy = _eval(samples, evaluator, reconstruct=lambda x: x + rng.normal(0, 0.05, x.shape).astype(np.float32))
    assert noisy["rows"]["Reconstruction"]["fid"]["mean"] > 3 * noisy["rows"]["Real"]["fid"]["mean"]
    assert "| Reconstruction |" in to_markdown(noisy)
    with pytest.raises(ValueError, match="'Reconstruction' is a real-data row"):
        _eval(samples, evaluator, name="Reconstruction")


def test_style_accuracy_column_for_samples_that_carry_styles(test_clips, evaluator):
    """Against the style evaluator called by hand on the same motions."""
    torch.manual_seed(1)
    style_ev = MotionEvaluator(ActionRecognizer(63, 7), name="bandai-namco-2-style", skeleton="bandai-namco-2",
                               fps=20.0, length=60, label_names=test_clips.style_names, preprocess="facing-z,root-xyz")
    x, y = test_clips.windows(60, mode="random", rng=7)
    idx = np.concatenate([np.flatnonzero(y == c)[:20] for c in range(10)])
    styled = MotionSamples(positions=x[idx], labels=y[idx], label_names=list(test_clips.label_names),
                           skeleton=test_clips.skeleton, fps=20.0, styles=test_clips.styles[idx],
                           style_names=list(test_clips.style_names))
    res = _eval(styled, evaluator, style_evaluator=style_ev, reconstruct=lambda m: m)
    assert res["metrics"][-1] == "style_accuracy"
    by_hand = float((style_ev.logits(x[idx]).argmax(1).numpy() == test_clips.styles[idx]).mean())
    assert res["rows"]["Generated"]["style_accuracy"]["mean"] == pytest.approx(by_hand)  # all N used in each repeat
    assert res["rows"]["Reconstruction"]["style_accuracy"] == res["rows"]["Real"]["style_accuracy"]
    assert "Style acc." in to_markdown(res) and res["style_evaluator"]["classes"] == 7
    wrong = MotionSamples(positions=styled.positions, labels=styled.labels, label_names=styled.label_names,
                          skeleton=styled.skeleton, fps=20.0, styles=styled.styles, style_names=["a"] * 7)
    with pytest.raises(ValueError, match="style names"):
        _eval(wrong, evaluator, style_evaluator=style_ev)


def test_pipeline_reconstruction_is_decode_of_encode(shared_data, tmp_path):
    """Against the VQ-VAE called by hand, with and without snapping to the codebook."""
    from flowkit_motion.config import load_config
    from flowkit_motion.pipeline import load
    from flowkit_motion.run import train_run

    train = load_dataset("bandai-namco-2", split="train")
    clips = train.subset(list(range(0, len(train), 40)))
    train_run(load_config("dsdfm", profile="tiny", overrides=["stage2.train.epochs=1"]), tmp_path / "run",
              clips=clips, progress=False, device="cpu", log=lambda m: None)
    pipe = load(tmp_path / "run", device="cpu")
    x, _ = clips.windows(60)
    x = x[:6]
    with torch.no_grad():
        z = pipe.vqvae.encode(torch.as_tensor(x))
        by_hand = pipe.vqvae.decode(z).numpy()
        snapped = pipe.vqvae.decode(pipe.vqvae.quantize(z)[0]).numpy()
    np.testing.assert_allclose(pipe.reconstruct(x), by_hand, atol=1e-5)
    np.testing.assert_allclose(pipe.reconstruct(x, snap=True), snapped, atol=1e-5)
    assert not np.allclose(by_hand, snapped, atol=1e-4)
    assert "snap=false" in pipe.describe_reconstruction() and "snap=true" in pipe.describe_reconstruction(True)
