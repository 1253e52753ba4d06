"""The two-stage pipeline on real Bandai-Namco-2 clips: train, load, sample, errors.

The fixture trains the ``tiny`` profile (seconds) on a label-stratified subset of the real
training split, so every test here runs the code path a user runs, on real motions.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import flowkit.couplers
import flowkit.objectives
from flowkit.types import Batch
from flowkit_motion.cli import main as cli_main
from flowkit_motion.method.config import load_config
from flowkit_motion.method.latents import LatentStats, extract_latents, training_windows
from flowkit_motion.method.pipeline import MotionPipeline, load
from flowkit_motion.method.schema import ConfigError
from flowkit_motion.method.stage2 import build_model, train_stage2
from flowkit_motion.method.train import train_run

CLIPS_PER_LABEL = 12


def _subset(clips, per_label: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    index = []
    for c in range(len(clips.label_names)):
        rows = np.nonzero(clips.labels == c)[0]
        index += rng.choice(rows, size=min(per_label, rows.size), replace=False).tolist()
    return clips.subset(sorted(index))


@pytest.fixture(scope="module")
def train_clips(shared_data):
    from flowkit_motion.data import load_dataset

    return _subset(load_dataset("bandai-namco-2", split="train"), CLIPS_PER_LABEL)


@pytest.fixture(scope="module")
def tiny_run(train_clips, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "dsdfm-tiny"
    cfg = load_config("dsdfm", profile="tiny")
    train_run(cfg, out, clips=train_clips, progress=False, device="cpu", log=lambda m: None)
    return out


@pytest.fixture(scope="module")
def pipe(tiny_run) -> MotionPipeline:
    return load(tiny_run, device="cpu")


def test_run_folder_records_the_resolved_config_and_shapes(tiny_run, train_clips):
    from flowkit_motion.method.rundir import read_run_config

    cfg = read_run_config(tiny_run)
    assert cfg["method"] == {**cfg["method"], "name": "dsdfm", "profile": "tiny"}
    meta = json.loads((tiny_run / "meta.json").read_text())
    assert meta["complete"] and meta["num_train_clips"] == len(train_clips)
    assert meta["label_names"] == train_clips.label_names and meta["num_joints"] == 21
    L, D = meta["latent_shape"]
    assert L == cfg["data"]["window"] // 4 and D > 0
    # one config in one schema; what each stage's trainer ran with is recorded in meta.json
    assert [p.relative_to(tiny_run).as_posix() for p in tiny_run.rglob("*.toml")] == ["config.toml"]
    assert meta["stage1"]["trainer"]["max_steps"] == cfg["stage1"]["train"]["max_steps"]
    assert meta["stage2"]["trainer"]["lr"] == cfg["stage2"]["train"]["lr"]


def test_batches_larger_than_a_small_dataset_are_lowered_and_recorded(train_clips, tiny_run, tmp_path):
    from flowkit_motion.method.rundir import read_run_config

    few = train_clips.subset(list(range(6)))  # 6 stage-1 windows (batch 16), 12 latents (batch 64)
    lines: list[str] = []
    out = train_run(
        load_config("dsdfm", profile="tiny"),
        tmp_path / "few",
        clips=few,
        progress=False,
        device="cpu",
        log=lines.append,
    )
    assert (
        "stage 1: batch_size 16 is larger than the 6 training items; using batch_size 6 (one batch per epoch)" in lines
    )
    assert (
        "stage 2: batch_size 64 is larger than the 12 training items; using batch_size 12 (one batch per epoch)"
        in lines
    )
    meta = json.loads((out / "meta.json").read_text())
    assert meta["batch_size_lowered"] == {
        "stage1": {"configured": 16, "used": 6},
        "stage2": {"configured": 64, "used": 12},
    }
    cfg = read_run_config(out)
    assert cfg["stage1"]["train"]["batch_size"] == 6 and cfg["stage2"]["train"]["batch_size"] == 12
    assert meta["stage1"]["trainer"]["batch_size"] == 6 and meta["stage2"]["trainer"]["batch_size"] == 12
    assert sorted(meta["checksums"]) == ["stage1/vqvae.pt", "stage2/model.pt"]
    # unfinished after stage 1: a resume with the configured sizes continues (the lowered ones
    # are the run's own), one with another setting is refused naming the key
    meta["complete"] = False
    del meta["stages"]["stage2"]
    (out / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ConfigError, match=r"stage2\.train\.lr \(run [0-9.e-]+, now 0\.5\)"):
        train_run(
            load_config("dsdfm", profile="tiny", overrides=["stage2.train.lr=0.5"]),
            out,
            clips=few,
            progress=False,
            device="cpu",
            resume=True,
            log=lambda m: None,
        )
    lines.clear()
    train_run(
        load_config("dsdfm", profile="tiny"),
        out,
        clips=few,
        progress=False,
        device="cpu",
        resume=True,
        log=lines.append,
    )
    assert "resuming " + str(out) + " (finished stages: stage1)" in lines
    assert "stage 1: finished earlier; reusing its VQ-VAE" in lines
    again = json.loads((out / "meta.json").read_text())
    assert again["complete"] is True and again["batch_size_lowered"] == meta["batch_size_lowered"]
    assert again["checksums"]["stage1/vqvae.pt"] == meta["checksums"]["stage1/vqvae.pt"]
    # data larger than a batch: the configured sizes are used as they are
    big = json.loads((tiny_run / "meta.json").read_text())
    assert big["batch_size_lowered"] == {} and big["skipped_files"] == []
    assert read_run_config(tiny_run)["stage2"]["train"]["batch_size"] == 64


def test_a_lowered_batch_splits_evenly_over_torchrun_processes(monkeypatch):
    from flowkit_motion.method.train import fit_batch_to_data

    monkeypatch.setenv("WORLD_SIZE", "4")
    notes: list[str] = []
    cfg = {"stage2": {"train": {"batch_size": 64}}}
    assert fit_batch_to_data(cfg, "stage2", 38, 64, notes.append) == {"configured": 64, "used": 36}
    assert cfg["stage2"]["train"]["batch_size"] == 36 and "using batch_size 36" in notes[0]
    # no drop_last: a short batch trains; fewer items than processes: left to the trainer's error
    assert (
        fit_batch_to_data({"stage2": {"train": {"batch_size": 64, "drop_last": False}}}, "stage2", 38, 64, notes.append)
        is None
    )
    assert fit_batch_to_data({"stage1": {"train": {}}}, "stage1", 3, 16, notes.append) is None and len(notes) == 1


def test_sample_two_lines_returns_labelled_motions(pipe, train_clips):
    motions = pipe.sample(6, label="run")
    assert motions.positions.shape == (6, 60, 21, 3) and motions.positions.dtype == np.float32
    assert np.isfinite(motions.positions).all()
    run = train_clips.label_names.index("run")
    assert (motions.labels == run).all() and motions.label_name(0) == "run"
    assert motions.skeleton.name == "bandai-namco-2" and motions.fps == 20.0
    # no label on a conditional run: every action equally often
    balanced = pipe.sample(20, seed=1)
    assert np.bincount(balanced.labels, minlength=10).tolist() == [2] * 10
    # per-sample labels, by name or index
    mixed = pipe.sample(3, label=["walk", 3, "wave-left-hand"])
    assert mixed.labels.tolist() == [0, 3, 5]


def test_sampling_is_seeded_and_decodes_the_flow_latents(pipe):
    a = pipe.sample(4, label=0, seed=3).positions
    b = pipe.sample(4, label=0, seed=3).positions
    c = pipe.sample(4, label=0, seed=4).positions
    assert np.array_equal(a, b) and not np.allclose(a, c)
    # sample == decode(sample_latents): one path, no hidden post-processing
    z, labels, nfe = pipe.sample_latents(4, label=0, seed=3)
    assert np.allclose(pipe.decode(z), a, atol=1e-5) and nfe >= 1
    # the sampler can be swapped by name at sampling time (DerODE alone: one Euler step)
    z1, _, nfe1 = pipe.sample_latents(4, label=0, seed=3, sampler={"name": "euler", "steps": 1})
    assert nfe1 == 1 and z1.shape == z.shape
    # snapping at sampling time decodes codebook vectors: the motion of the nearest codes
    snapped = pipe.sample(4, label=0, seed=3, snap=True).positions
    assert np.allclose(snapped, pipe.decode(z, snap=True), atol=1e-5) and not np.allclose(snapped, a, atol=1e-4)


def test_samples_save_and_load_round_trip(pipe, tmp_path):
    from flowkit_motion.data import load_samples, read_bvh

    motions = pipe.sample(3, label="walk")
    path = pipe.save(motions, tmp_path / "s.npz")
    back = load_samples(path)
    assert np.array_equal(back.positions, motions.positions) and back.labels.tolist() == motions.labels.tolist()
    assert back.label_names == pipe.label_names
    paths = pipe.write_bvh(motions, tmp_path / "bvh")
    assert len(paths) == 3 and paths[0].name == "0000_walk.bvh"
    bvh = read_bvh(paths[0])
    assert bvh.positions.shape[0] == 60


def test_bad_labels_name_the_valid_ones(pipe):
    with pytest.raises(ValueError, match=r"unknown label 'jog'.*valid labels: walk, walk-turn-left"):
        pipe.sample(2, label="jog")
    with pytest.raises(ValueError, match=r"unknown label 'runn' \(did you mean 'run'\?\)"):
        pipe.sample(2, label="runn")
    with pytest.raises(ValueError, match=r"label index 10 is out of range; valid: 0=walk"):
        pipe.sample(2, label=10)
    with pytest.raises(ValueError, match=r"got 2 labels for n=3"):
        pipe.sample(3, label=["walk", "run"])
    with pytest.raises(ValueError, match=r"n must be a positive integer"):
        pipe.sample(0)


def test_wrong_joint_count_and_incompatible_sampler_are_refused(pipe):
    with pytest.raises(ValueError, match=r"have 22 joints but run .* was trained on 21"):
        pipe.encode(np.zeros((2, 60, 22, 3), dtype=np.float32))
    with pytest.raises(ValueError, match=r"have 30 frames but the run's window is 60"):
        pipe.encode(np.zeros((2, 30, 21, 3), dtype=np.float32))
    with pytest.raises(ConfigError, match=r"sampler 'vp_sde' integrates a score"):
        pipe.sample(2, sampler={"name": "vp_sde"})
    with pytest.raises(ConfigError, match=r"unknown option 'etta' \(did you mean 'eta'\?\)"):
        pipe.sample(2, sampler={"etta": 0.5})


def test_missing_and_incomplete_runs_are_named(tmp_path, tiny_run):
    import shutil

    with pytest.raises(FileNotFoundError, match="does not exist"):
        load(tmp_path / "nope")
    broken = tmp_path / "broken"
    shutil.copytree(tiny_run, broken)
    (broken / "meta.json").unlink()
    with pytest.raises(FileNotFoundError, match="meta.json is missing"):
        load(broken)
    shutil.copy(tiny_run / "meta.json", broken / "meta.json")
    (broken / "stage2" / "model.pt").unlink()
    with pytest.raises(FileNotFoundError, match="stage-2 checkpoint .* is missing"):
        load(broken)


def test_empty_dataset_is_refused_before_anything_is_written(train_clips, tmp_path):
    empty = train_clips.subset([])
    with pytest.raises(ValueError, match="empty"):
        train_run(load_config("dsdfm", profile="tiny"), tmp_path / "r", clips=empty, log=lambda m: None)
    assert not (tmp_path / "r").exists()
    with pytest.raises(ValueError, match="holds no clips"):
        training_windows(empty, 60, 1, 0)


def test_existing_run_folder_is_not_overwritten_silently(tiny_run):
    with pytest.raises(ValueError, match="holds a complete run; replace it with: .*overwrite=True"):
        train_run(load_config("dsdfm", profile="tiny"), tiny_run, log=lambda m: None)


def test_stage1_from_shares_the_latent_space_and_checks_compatibility(tiny_run, train_clips, tmp_path, pipe):
    out = tmp_path / "fm"
    cfg = load_config("fm-random", profile="tiny", cond="none", overrides=["stage2.train.epochs=1"])
    train_run(cfg, out, clips=train_clips, stage1_from=tiny_run, progress=False, device="cpu", log=lambda m: None)
    other = load(out, device="cpu")
    x, _ = train_clips.windows(60)
    assert torch.equal(extract_latents(other.vqvae, x[:8]), extract_latents(pipe.vqvae, x[:8]))
    assert not other.conditional and (other.sample(3).labels == -1).all()
    with pytest.raises(ValueError, match="trained unconditionally"):
        other.sample(2, label="run")
    bad = load_config("fm-random", profile="tiny", overrides=["data.window=32"])
    with pytest.raises(ConfigError, match=r"incompatible --stage1-from .*data.window is 60"):
        train_run(bad, tmp_path / "bad", clips=train_clips, stage1_from=tiny_run, log=lambda m: None)


def test_stage1_from_trains_the_same_stage2_as_a_run_from_scratch(tiny_run, train_clips, tmp_path):
    # what docs/quality.md's retraining recipe relies on: stage 2 is seeded by the config
    # alone, so reusing a VQ-VAE with --stage1-from gives the weights the one-command run gives
    out = tmp_path / "again"
    train_run(
        load_config("dsdfm", profile="tiny"),
        out,
        clips=train_clips,
        stage1_from=tiny_run,
        progress=False,
        device="cpu",
        log=lambda m: None,
    )
    fresh = torch.load(tiny_run / "stage2" / "model.pt", weights_only=True)["state_dict"]
    reused = torch.load(out / "stage2" / "model.pt", weights_only=True)["state_dict"]
    assert fresh.keys() == reused.keys() and len(fresh) > 10
    assert all(torch.equal(fresh[k], reused[k]) for k in fresh)


def test_cli_sample_writes_a_sample_file(tiny_run, tmp_path, capsys):
    from flowkit_motion.data import load_samples

    out = tmp_path / "cli.npz"
    code = cli_main(
        [
            "sample",
            "--run",
            str(tiny_run),
            "--n",
            "5",
            "--label",
            "run",
            "--steps",
            "5",
            "--no-progress",
            "--out",
            str(out),
        ]
    )
    assert code == 0, capsys.readouterr().err
    assert "divsde(steps=5, eta=0.1)" in capsys.readouterr().out
    assert load_samples(out).positions.shape == (5, 60, 21, 3)
    snapped = tmp_path / "snap.npz"
    assert (
        cli_main(
            [
                "sample",
                "--run",
                str(tiny_run),
                "--n",
                "5",
                "--label",
                "run",
                "--steps",
                "5",
                "--snap",
                "--no-progress",
                "--out",
                str(snapped),
            ]
        )
        == 0
    )
    assert not np.allclose(load_samples(snapped).positions, load_samples(out).positions, atol=1e-4)
    code = cli_main(["sample", "--run", str(tiny_run), "--n", "2", "--label", "jog", "--out", str(out) + ".new.npz"])
    assert code == 2 and "valid labels: walk" in capsys.readouterr().err


def test_stage2_training_on_real_latents_lowers_the_loss(pipe, train_clips):
    """A short DerODE training on real encoder latents: held-out loss drops clearly."""
    cfg = load_config(
        "dsdfm",
        profile="tiny",
        overrides=[
            "stage2.train.epochs=30",
            "stage2.train.batch_size=64",
            "stage2.train.lr=2e-3",
            "stage2.train.ema_decay=0.9",
            "stage2.drift.width=64",
        ],
    )
    x, y = training_windows(train_clips, 60, 4, seed=5)
    z = extract_latents(pipe.vqvae, x)
    stats = LatentStats.fit(z[: len(z) // 2])
    zn, y = stats.normalize(z), torch.as_tensor(y)
    train, held = slice(0, len(z) // 2), slice(len(z) // 2, None)
    objective = flowkit.objectives.build("derode", lambda_cl=0.3)

    def held_out_loss(model) -> float:
        g = torch.Generator().manual_seed(123)  # the same noise, times and pairs for both models
        z0 = zn[held]
        z1 = torch.randn(z0.shape, generator=g)
        z0, z1, yy = flowkit.couplers.build("exact_ot").pair(z0, z1, y0=y[held])
        with torch.no_grad():
            return float(objective(model.eval(), Batch(z0, z1, yy), g).metrics["drift"])

    torch.manual_seed(0)
    untrained = build_model(cfg, tuple(zn.shape[1:]), 10)
    before = held_out_loss(untrained)
    trained, result = train_stage2(cfg, zn[train], y[train], 10, progress=False, device="cpu")
    after = held_out_loss(trained)
    assert result.steps >= 12
    assert after < 0.8 * before, (before, after)


def _nearest_centroid(train_z: torch.Tensor, train_y: torch.Tensor, num_classes: int):
    means = torch.stack(
        [train_z[train_y == c].reshape(int((train_y == c).sum()), -1).mean(0) for c in range(num_classes)]
    )
    return lambda z: torch.cdist(z.reshape(z.shape[0], -1), means).argmin(1)


@pytest.mark.slow
def test_conditional_samples_follow_their_labels(shared_data, tmp_path):
    """A short cpu-quick run: generated latents and motions carry their action.

    Checked independently of the flow by a nearest-class-mean classifier fitted on real
    training latents (measured: 0.45 with these settings), and by the action-recognition
    evaluator on the decoded motions when it is cached and the short stage 1 reconstructs
    real motions recognisably (with 100 VQ-VAE steps it does not: the evaluator saw 0.17
    on generated motions). Chance is 1/10.
    """
    from flowkit_motion.data import load_dataset

    clips = load_dataset("bandai-namco-2", split="train")
    cfg = load_config(
        "dsdfm",
        profile="cpu-quick",
        overrides=[
            "stage1.train.max_steps=100",
            "stage1.evaluate=false",
            "stage2.train.epochs=10",
        ],
    )
    run = train_run(cfg, tmp_path / "run", clips=clips, progress=False, device="cpu", log=lambda m: None)
    pipe = load(run, device="cpu")
    C = len(pipe.label_names)
    x, y = clips.windows(60, mode="eval")
    classify = _nearest_centroid(pipe.encode(x), torch.as_tensor(y), C)
    per_label = 20
    labels = torch.arange(C).repeat_interleave(per_label)
    z, _, _ = pipe.sample_latents(len(labels), label=labels, seed=0)
    latent_acc = float((classify(z) == labels).float().mean())
    assert latent_acc > 0.3, latent_acc
    try:
        from flowkit_motion.eval import load_evaluator

        ev = load_evaluator("bandai-namco-2", train_if_missing=False, log=None)
    except (ImportError, FileNotFoundError):
        return  # the evaluator is trained by its own tests / the demo; the latent check stands
    # the evaluator judges decoded motions, so it can only see the labels through a
    # decoder that reconstructs real motions recognisably; measure that first
    with torch.no_grad():
        recon = pipe.vqvae.reconstruct(torch.as_tensor(x[::12]))
    recon_acc = float((ev.logits(recon).argmax(1) == torch.as_tensor(y[::12])).float().mean())
    if recon_acc < 0.5:
        return  # this short stage 1 decodes too coarsely for the evaluator (measured: 100 steps)
    acc = float((ev.logits(pipe.decode(z)).argmax(1) == labels).float().mean())
    assert acc > 0.3, (acc, recon_acc, latent_acc)


def test_an_interrupted_stage_is_not_recorded_as_a_finished_run(tmp_path):
    """A signal-stopped trainer returns interrupted=True: the driver must refuse to mark the run complete."""
    from types import SimpleNamespace

    from flowkit_motion.errors import RunInterrupted
    from flowkit_motion.method.resume import stop_if_interrupted

    stop_if_interrupted(SimpleNamespace(interrupted=False, steps=5), "stage 2", tmp_path)
    with pytest.raises(RunInterrupted, match="stage 2 was interrupted at step 5"):
        stop_if_interrupted(SimpleNamespace(interrupted=True, steps=5), "stage 2", tmp_path)
