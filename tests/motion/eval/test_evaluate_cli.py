"""The evaluation protocol and the evaluate / train-evaluator commands on real Bandai-Namco-2 clips."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from flowkit_motion.cli import main
from flowkit_motion.data import MotionSamples, load_dataset, save_samples
from flowkit_motion.eval import ActionRecognizer, MotionEvaluator, evaluate_samples, to_markdown

N = 200  # per set: small for speed, >= the 200 diversity pairs


@pytest.fixture(scope="module")
def test_clips(shared_data):
    return load_dataset("bandai-namco-2", split="test")


@pytest.fixture(scope="module")
def evaluator(test_clips) -> MotionEvaluator:
    """An untrained (seeded) network: the protocol's bookkeeping does not depend on training."""
    torch.manual_seed(0)
    return MotionEvaluator(
        ActionRecognizer(63, 10),
        name="bandai-namco-2",
        skeleton="bandai-namco-2",
        fps=20.0,
        length=60,
        label_names=test_clips.label_names,
        preprocess="facing-z,root-xyz",
    )


@pytest.fixture(scope="module")
def real_samples(test_clips) -> MotionSamples:
    """Real test windows posing as generated samples: 20 per class."""
    x, y = test_clips.windows(60, mode="random", rng=123)
    idx = np.concatenate([np.flatnonzero(y == c)[:20] for c in range(10)])
    return MotionSamples(
        positions=x[idx],
        labels=y[idx],
        label_names=list(test_clips.label_names),
        skeleton=test_clips.skeleton,
        fps=20.0,
    )


def run_eval(samples, evaluator, **kw):
    opts = dict(n=N, repeats=3, windows_per_clip=1, kid_subsets=10, evaluator=evaluator)
    opts.update(kw)
    return evaluate_samples(samples, "bandai-namco-2", **opts)


def test_real_motions_score_like_the_real_row_and_noise_scores_worse(real_samples, evaluator):
    res = run_eval(real_samples, evaluator)
    assert res["mode"] == "conditional" and list(res["rows"]) == ["Real", "Generated"]
    assert res["metrics"] == ["fid", "kid", "precision", "recall", "diversity", "accuracy", "multimodality"]
    real, gen = res["rows"]["Real"], res["rows"]["Generated"]
    for row in (real, gen):
        assert all(row[m]["repeats"] == 3 and row[m]["interval"] >= 0 for m in res["metrics"])
    # the same kind of data: the generated row's FID is within a factor of the Real row's
    assert gen["fid"]["mean"] < 3 * real["fid"]["mean"] + 0.05
    noisy = MotionSamples(
        positions=real_samples.positions
        + np.random.default_rng(0).normal(0, 0.05, real_samples.positions.shape).astype(np.float32),
        labels=real_samples.labels,
        label_names=real_samples.label_names,
        skeleton=real_samples.skeleton,
        fps=20.0,
    )
    res_noisy = run_eval(noisy, evaluator)
    assert res_noisy["rows"]["Generated"]["fid"]["mean"] > 3 * gen["fid"]["mean"]
    assert res_noisy["rows"]["Real"] == res["rows"]["Real"]  # real rows depend only on seed and label counts
    md = to_markdown(res)
    assert md.startswith("| Method | FID ↓ | KID ↓") and "| Real |" in md and "| Generated |" in md


def test_unlabelled_samples_get_the_unconditional_metrics(real_samples, evaluator):
    s = MotionSamples(
        positions=real_samples.positions,
        labels=np.full(len(real_samples), -1),
        label_names=[],
        skeleton=real_samples.skeleton,
        fps=20.0,
    )
    res = run_eval(s, evaluator, repeats=2)
    assert res["mode"] == "unconditional"
    assert list(res["rows"]["Generated"]) == ["fid", "kid", "precision", "recall", "diversity"]


def test_larger_files_are_subsampled_per_repeat(real_samples, evaluator):
    res = run_eval(real_samples, evaluator, n=N, repeats=2)
    big = MotionSamples(
        positions=np.concatenate([real_samples.positions] * 2),
        labels=np.concatenate([real_samples.labels] * 2),
        label_names=real_samples.label_names,
        skeleton=real_samples.skeleton,
        fps=20.0,
    )
    res_big = run_eval(big, evaluator, n=N, repeats=2)
    assert res_big["num_samples"] == 2 * N and res["num_samples"] == N
    # stratified: every repeat keeps 20 per class, so the real rows (drawn per label count) coincide
    assert res_big["rows"]["Real"] == res["rows"]["Real"]
    assert res_big["rows"]["Generated"]["fid"]["values"] != res["rows"]["Generated"]["fid"]["values"]


def test_bad_sample_files_are_refused(real_samples, evaluator, test_clips):
    with pytest.raises(ValueError, match=r"samples: 200 motions but n=1000 .* pass n=200"):
        run_eval(real_samples, evaluator, n=1000)
    short = MotionSamples(
        positions=real_samples.positions[:, :50],
        labels=real_samples.labels,
        label_names=real_samples.label_names,
        skeleton=real_samples.skeleton,
        fps=20.0,
    )
    with pytest.raises(ValueError, match="have 50 frames .* expects exactly 60"):
        run_eval(short, evaluator)
    fps30 = MotionSamples(
        positions=real_samples.positions,
        labels=real_samples.labels,
        label_names=real_samples.label_names,
        skeleton=real_samples.skeleton,
        fps=30.0,
    )
    with pytest.raises(ValueError, match="30 fps but the bandai-namco-2 evaluator needs 20 fps"):
        run_eval(fps30, evaluator)
    nan = real_samples.positions.copy()
    nan[7, 10, 3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN or inf in 1 motion"):
        run_eval(
            MotionSamples(
                positions=nan,
                labels=real_samples.labels,
                label_names=real_samples.label_names,
                skeleton=real_samples.skeleton,
                fps=20.0,
            ),
            evaluator,
        )
    from flowkit_motion.data import get_skeleton

    smpl = MotionSamples(
        positions=np.zeros((N, 60, 24, 3), np.float32),
        labels=np.full(N, -1),
        label_names=[],
        skeleton=get_skeleton("smpl-24"),
        fps=20.0,
    )
    with pytest.raises(ValueError, match="skeleton 'smpl-24' but the bandai-namco-2 evaluator needs 'bandai-namco-2'"):
        run_eval(smpl, evaluator)
    renamed = MotionSamples(
        positions=real_samples.positions,
        labels=real_samples.labels,
        label_names=[n.upper() for n in real_samples.label_names],
        skeleton=real_samples.skeleton,
        fps=20.0,
    )
    with pytest.raises(ValueError, match="label names .* differ"):
        run_eval(renamed, evaluator)
    few = real_samples.labels.copy()
    few[few == 3] = 4  # class 3 absent, class 4 doubled: fine; now make class 5 tiny
    few[np.flatnonzero(few == 5)[:15]] = 6
    s = MotionSamples(
        positions=real_samples.positions,
        labels=few,
        label_names=real_samples.label_names,
        skeleton=real_samples.skeleton,
        fps=20.0,
    )
    with pytest.raises(ValueError, match=r"classes \['wave-left-hand'\] have fewer than multimodality_pairs=20"):
        run_eval(s, evaluator)


def write_sample_file(samples: MotionSamples, evaluator: MotionEvaluator, folder) -> tuple:
    """The samples as a sample file and the evaluator as a file, for the command line."""
    path = save_samples(
        folder / "gen.npz", samples.positions, samples.labels, samples.label_names, "bandai-namco-2", 20
    )
    return path, evaluator.save(folder / "ev.pt")


def test_evaluate_command_writes_json_and_markdown(real_samples, evaluator, tmp_path, capsys):
    path, ev_file = write_sample_file(real_samples, evaluator, tmp_path)
    rc = main(
        [
            "evaluate",
            "--samples",
            str(path),
            "--evaluator",
            str(ev_file),
            "--n",
            str(N),
            "--repeats",
            "2",
            "--out",
            str(tmp_path / "res"),
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0 and "| Real |" in out
    data = json.loads((tmp_path / "res.json").read_text())
    assert data["rows"]["Generated"]["accuracy"]["repeats"] == 2
    assert (tmp_path / "res.md").read_text().startswith("| Method |")
    rc = main(["evaluate", "--samples", str(path), "--evaluator", str(ev_file), "--n", "5000"])
    assert rc == 2 and "pass n=200" in capsys.readouterr().err


@pytest.mark.slow
def test_train_evaluator_command_then_evaluate_real_clips(shared_data, tmp_path, capsys):
    """Full recipe through the CLI, then real held-out clips as samples: accuracy >= 0.9."""
    ev_file = tmp_path / "bn2.pt"
    assert main(["train-evaluator", "--data", "bandai-namco-2", "--out", str(ev_file)]) == 0
    out = capsys.readouterr().out
    acc = float(out.split("test-split accuracy: ")[1].split()[0])
    assert acc >= 0.90
    test = load_dataset("bandai-namco-2", split="test")
    x, y = test.windows(60, mode="eval")
    path = save_samples(tmp_path / "real.npz", x, y, test.label_names, "bandai-namco-2", 20.0)
    assert (
        main(
            [
                "evaluate",
                "--samples",
                str(path),
                "--evaluator",
                str(ev_file),
                "--n",
                str(len(y)),
                "--repeats",
                "3",
                "--out",
                str(tmp_path / "r"),
            ]
        )
        == 0
    )
    rows = json.loads((tmp_path / "r.json").read_text())["rows"]
    assert rows["Generated"]["accuracy"]["mean"] >= 0.90 and rows["Real"]["accuracy"]["mean"] >= 0.85


@pytest.mark.slow
def test_style_evaluator_recognises_the_styles_of_real_clips(shared_data, tmp_path, capsys):
    """The same recipe on style labels; real held-out clips carrying their styles score >= 0.9."""
    from flowkit_motion.data import load_samples

    ev_file = tmp_path / "style.pt"
    assert main(["train-evaluator", "--target", "style", "--out", str(ev_file)]) == 0
    out = capsys.readouterr().out
    assert float(out.split("style test-split accuracy: ")[1].split()[0]) >= 0.90
    test = load_dataset("bandai-namco-2", split="test")
    x, y = test.windows(60, mode="eval")
    path = save_samples(
        tmp_path / "real.npz",
        x,
        y,
        test.label_names,
        "bandai-namco-2",
        20.0,
        styles=test.styles,
        style_names=test.style_names,
    )
    assert load_samples(path).style_names == list(test.style_names)
    untrained = tmp_path / "action.pt"
    torch.manual_seed(0)
    MotionEvaluator(
        ActionRecognizer(63, 10),
        name="bandai-namco-2",
        skeleton="bandai-namco-2",
        fps=20.0,
        length=60,
        label_names=test.label_names,
        preprocess="facing-z,root-xyz",
    ).save(untrained)
    assert (
        main(
            [
                "evaluate",
                "--samples",
                str(path),
                "--evaluator",
                str(untrained),
                "--style-evaluator",
                str(ev_file),
                "--n",
                str(len(y)),
                "--repeats",
                "2",
                "--out",
                str(tmp_path / "r"),
            ]
        )
        == 0
    )
    rows = json.loads((tmp_path / "r.json").read_text())["rows"]
    assert rows["Generated"]["style_accuracy"]["mean"] >= 0.90 and rows["Real"]["style_accuracy"]["mean"] >= 0.85


# -- the Reconstruction row and the style-accuracy column ------------------------------
def test_identity_reconstruction_reproduces_the_real_row_and_noise_degrades_it(real_samples, evaluator):
    samples = real_samples
    plain = run_eval(samples, evaluator, repeats=2)
    same = run_eval(samples, evaluator, repeats=2, reconstruct=lambda x: x, reconstruct_note="identity")
    assert list(same["rows"]) == ["Real", "Reconstruction", "Generated"]
    assert same["rows"]["Reconstruction"] == same["rows"]["Real"]  # same windows, same random draws
    assert same["rows"]["Real"] == plain["rows"]["Real"] and same["rows"]["Generated"] == plain["rows"]["Generated"]
    assert "Reconstruction: the Real row's test windows through identity" in same["notes"]
    rng = np.random.default_rng(0)
    noisy = run_eval(
        samples, evaluator, repeats=2, reconstruct=lambda x: x + rng.normal(0, 0.05, x.shape).astype(np.float32)
    )
    assert noisy["rows"]["Reconstruction"]["fid"]["mean"] > 3 * noisy["rows"]["Real"]["fid"]["mean"]
    assert "| Reconstruction |" in to_markdown(noisy)
    with pytest.raises(ValueError, match="'Reconstruction' is a real-data row"):
        run_eval(samples, evaluator, repeats=2, name="Reconstruction")


def test_style_accuracy_column_for_samples_that_carry_styles(test_clips, evaluator):
    """Against the style evaluator called by hand on the same motions."""
    torch.manual_seed(1)
    style_ev = MotionEvaluator(
        ActionRecognizer(63, 7),
        name="bandai-namco-2-style",
        skeleton="bandai-namco-2",
        fps=20.0,
        length=60,
        label_names=test_clips.style_names,
        preprocess="facing-z,root-xyz",
    )
    x, y = test_clips.windows(60, mode="random", rng=123)  # the windows of real_samples, with their clips' styles
    idx = np.concatenate([np.flatnonzero(y == c)[:20] for c in range(10)])
    styled = MotionSamples(
        positions=x[idx],
        labels=y[idx],
        label_names=list(test_clips.label_names),
        skeleton=test_clips.skeleton,
        fps=20.0,
        styles=test_clips.styles[idx],
        style_names=list(test_clips.style_names),
    )
    res = run_eval(styled, evaluator, repeats=2, style_evaluator=style_ev, reconstruct=lambda m: m)
    assert res["metrics"][-1] == "style_accuracy"
    by_hand = float((style_ev.logits(x[idx]).argmax(1).numpy() == test_clips.styles[idx]).mean())
    assert res["rows"]["Generated"]["style_accuracy"]["mean"] == pytest.approx(by_hand)  # all N used in each repeat
    assert res["rows"]["Reconstruction"]["style_accuracy"] == res["rows"]["Real"]["style_accuracy"]
    assert "Style acc." in to_markdown(res) and res["style_evaluator"]["classes"] == 7
    wrong = MotionSamples(
        positions=styled.positions,
        labels=styled.labels,
        label_names=styled.label_names,
        skeleton=styled.skeleton,
        fps=20.0,
        styles=styled.styles,
        style_names=["a"] * 7,
    )
    with pytest.raises(ValueError, match="style names"):
        run_eval(wrong, evaluator, repeats=2, style_evaluator=style_ev)


def test_pipeline_reconstruction_is_decode_of_encode(shared_data, tmp_path):
    """Against the VQ-VAE called by hand, with and without snapping to the codebook."""
    from flowkit_motion.method.config import load_config
    from flowkit_motion.method.pipeline import load
    from flowkit_motion.method.train import train_run

    train = load_dataset("bandai-namco-2", split="train")
    clips = train.subset(list(range(0, len(train), 40)))
    train_run(
        load_config("dsdfm", profile="tiny", overrides=["stage2.train.epochs=1"]),
        tmp_path / "run",
        clips=clips,
        progress=False,
        device="cpu",
        log=lambda m: None,
    )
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


def test_options_that_do_not_fit_the_source_are_one_line_errors(tmp_path, capsys):
    """Checked before any file is read: the sampling options need a run, --reconstruct-from a sample file."""
    from flowkit_motion.eval.source import evaluate_source

    missing = str(tmp_path / "none.npz")
    for args, pattern in (
        (["--samples", missing, "--guidance", "2"], "--guidance: applies only when sampling a run"),
        (["--samples", missing, "--style", "elderly"], "--style: applies only when sampling a run"),
        (["--samples", missing, "--no-snap"], "--snap: applies only when sampling a run"),
        (["--run", str(tmp_path), "--reconstruct-from", str(tmp_path)], "--reconstruct-from: applies to a sample file"),
        (["--run", str(tmp_path), "--guidance", "-1"], "--guidance must be a finite number >= 0"),
        (["--samples", missing, "--takes"], "--takes: long takes are drawn from a model"),
        (["--run", str(tmp_path), "--takes", "--takes-clips", "0"], "--takes-clips: expected an integer >= 1"),
    ):
        assert main(["evaluate", *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and pattern in err[0], err
    with pytest.raises(ValueError, match="exactly one of samples"):
        evaluate_source(missing, str(tmp_path))
    with pytest.raises(ValueError, match="long_takes: drawn from a model"):
        evaluate_source(missing, long_takes={})
    assert list(tmp_path.iterdir()) == []


# -- plausibility rows -------------------------------------------------------------------
def test_plausibility_rows_beside_real_and_reconstruction(real_samples, evaluator):
    rng = np.random.default_rng(1)
    shake = lambda x: x + rng.normal(0, 0.01, x.shape).astype(np.float32)  # noqa: E731  1 cm jitter per joint
    res = run_eval(real_samples, evaluator, repeats=2, reconstruct=shake, reconstruct_note="jitter")
    plaus = res["plausibility"]
    assert list(plaus["rows"]) == ["Real", "Reconstruction", "Generated"] and plaus["feet"] == ["Toes_L", "Toes_R"]
    real, rec, gen = (plaus["rows"][r] for r in ("Real", "Reconstruction", "Generated"))
    # real windows posing as samples: rigid bones and real jerk; jitter: jerk and stretched bones
    assert gen["bone_std"]["mean"] < 0.01 and rec["bone_std"]["mean"] > 5
    assert 0.5 < gen["jerk"]["mean"] / real["jerk"]["mean"] < 2 and rec["jerk"]["mean"] > 5 * real["jerk"]["mean"]
    assert real["jerk"]["interval"] > 0 and plaus["windows"] == 579
    assert set(plaus["actions"]["Generated"]) == set(real_samples.label_names)
    assert len(plaus["standing"]) == 6
    md = to_markdown(res)
    assert "| Plausibility | Skating (share) ↓" in md and "| wave-left-hand | Reconstruction |" in md
    off = run_eval(real_samples, evaluator, repeats=2, plausibility=False)
    assert "plausibility" not in off and "Plausibility" not in to_markdown(off)


def test_foot_lock_is_a_row_of_its_own(real_samples, evaluator, tmp_path, capsys):
    t = np.arange(60) / 20.0
    sway = np.stack([0.05 * np.sin(2 * np.pi * 3 * t), 0 * t, 0.03 * np.cos(2 * np.pi * 2 * t)], -1)
    slid = MotionSamples(
        positions=(real_samples.positions + sway[None, :, None, :]).astype(np.float32),
        labels=real_samples.labels,
        label_names=real_samples.label_names,
        skeleton=real_samples.skeleton,
        fps=20.0,
    )
    res = run_eval(slid, evaluator, repeats=2, foot_lock=True)
    rows = res["plausibility"]["rows"]
    assert list(rows) == ["Real", "Generated", "Generated + foot lock"]
    own, locked = rows["Generated"], rows["Generated + foot lock"]
    assert locked["skating"]["mean"] < 0.5 * own["skating"]["mean"]  # the model's own row is still there, unlocked
    assert abs(locked["bone_std"]["mean"] - own["bone_std"]["mean"]) < 1e-3
    assert "| Generated + foot lock |" in to_markdown(res)
    with pytest.raises(ValueError, match="foot_lock: its row is a plausibility row"):
        run_eval(slid, evaluator, repeats=2, foot_lock=True, plausibility=False)
    path, ev = write_sample_file(slid, evaluator, tmp_path)
    out = tmp_path / "locked"
    common = ["evaluate", "--samples", str(path), "--evaluator", str(ev), "--n", str(N), "--repeats", "2"]
    assert main(common + ["--foot-lock", "--out", str(out)]) == 0
    assert "| Generated + foot lock |" in capsys.readouterr().out


def test_evaluate_command_feet_override_and_no_plausibility(real_samples, evaluator, tmp_path, capsys):
    path, ev = write_sample_file(real_samples, evaluator, tmp_path)
    common = ["evaluate", "--samples", str(path), "--evaluator", str(ev), "--n", str(N), "--repeats", "2"]
    rc = main(common + ["--feet", "Heel"])
    err = capsys.readouterr().err
    assert rc == 2 and "--feet: " in err and "'Heel'" in err and "Traceback" not in err
    rc = main(common + ["--feet", "Foot_L,Foot_R", "--out", str(tmp_path / "ankles")])
    assert rc == 0 and "feet Foot_L, Foot_R" in capsys.readouterr().out
    assert json.loads((tmp_path / "ankles.json").read_text())["plausibility"]["feet"] == ["Foot_L", "Foot_R"]
    rc = main(common + ["--no-plausibility", "--out", str(tmp_path / "off")])
    assert rc == 0 and "plausibility" not in json.loads((tmp_path / "off.json").read_text())
