"""Style conditioning and guidance through the motion pipeline and the real CLI.

Tiny-profile runs (seconds) on a stratified subset of the real Bandai-Namco-2 train
split: one conditioned on action and style, one on action only, one unconditional.
"""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
import torch

from flowkit_motion.method.config import load_config
from flowkit_motion.method.pipeline import load
from flowkit_motion.method.schema import ConfigError
from flowkit_motion.method.train import train_run

PER_CELL = 2


@pytest.fixture(scope="module")
def clips(shared_data):
    from flowkit_motion.data import load_dataset

    train = load_dataset("bandai-namco-2", split="train")
    rng = np.random.default_rng(0)
    index = []
    for a in range(len(train.label_names)):
        for s in range(len(train.style_names)):
            rows = np.nonzero((train.labels == a) & (train.styles == s))[0]
            index += rng.choice(rows, size=min(PER_CELL, rows.size), replace=False).tolist()
    return train.subset(sorted(index))


def _train(clips, out, cond, **kw):
    cfg = load_config("dsdfm", profile="tiny", cond=cond)
    train_run(cfg, out, clips=clips, progress=False, device="cpu", log=lambda m: None, **kw)
    return out


@pytest.fixture(scope="module")
def runs(clips, tmp_path_factory):
    root = tmp_path_factory.mktemp("style-runs")
    both = _train(clips, root / "action-style", "action+style")
    return {
        "action+style": both,
        "action": _train(clips, root / "action", "action", stage1_from=both),
        "none": _train(clips, root / "none", "none", stage1_from=both),
    }


def test_style_run_records_factors_and_samples_the_asked_style(runs, clips):
    pipe = load(runs["action+style"], device="cpu")
    assert pipe.factors == ("action", "style") and pipe.num_classes == (10, 7)
    assert pipe.style_names == clips.style_names
    state = torch.load(runs["action+style"] / "stage2" / "model.pt", weights_only=True)
    assert any("tables.1" in k for k in state["state_dict"])
    s = pipe.sample(4, label="walk", style="elderly", sampler={"steps": 3})
    assert s.labels.tolist() == [0] * 4 and s.styles.tolist() == [clips.style_names.index("elderly")] * 4
    # every (action, style) pair in turn when neither is given
    cond = pipe.labels_for(70)
    assert len(set(map(tuple, cond.tolist()))) == 70
    # the style changes the generated latents (same noise, same action; a tiny run moves little)
    z_elderly = pipe.sample_latents(4, "walk", {"steps": 3}, style="elderly")[0]
    z_youthful = pipe.sample_latents(4, "walk", {"steps": 3}, style="youthful")[0]
    assert not torch.equal(z_elderly, z_youthful)
    with pytest.raises(ValueError, match=r"unknown style 'old'.*valid styles: active, elderly, exhausted"):
        pipe.sample(2, label="walk", style="old")


def test_guidance_one_is_bitwise_plain_sampling_and_other_scales_differ(runs):
    pipe = load(runs["action+style"], device="cpu")
    plain = pipe.sample(6, label="run", style="active", sampler={"steps": 4})
    one = pipe.sample(6, label="run", style="active", sampler={"steps": 4}, guidance=1.0)
    assert np.array_equal(plain.positions, one.positions)
    z_plain = pipe.sample_latents(6, "run", {"steps": 4}, style="active")[0]
    z_strong = pipe.sample_latents(6, "run", {"steps": 4}, style="active", guidance=3.0)[0]
    assert not torch.equal(z_plain, z_strong)
    action_only = load(runs["action"], device="cpu")
    assert action_only.num_classes == 10 and action_only.sample(2, label="run", sampler={"steps": 2}).styles is None


def test_cond_dropout_is_a_checked_config_key():
    assert load_config("dsdfm", profile="tiny")["stage2"]["cond_dropout"] == 0.1
    with pytest.raises(ConfigError, match=r"stage2.cond_dropout' must be a probability in \[0, 1\)"):
        load_config("dsdfm", profile="tiny", overrides=["stage2.cond_dropout=1.5"])
    with pytest.raises(ConfigError, match=r"data.cond' must be one of"):
        load_config("dsdfm", profile="tiny", cond="mood")


def test_clips_without_a_style_are_refused_before_anything_is_written(clips, tmp_path):
    """A style run needs a style on every clip: a -1 (none) has no class in the drift."""
    unstyled = clips.subset(list(range(len(clips))))
    unstyled.styles[::5] = -1
    with pytest.raises(
        ValueError,
        match=rf"needs a style for every clip, but {len(range(0, len(clips), 5))} of "
        rf"{len(clips)} have none",
    ):
        _train(unstyled, tmp_path / "run", "action+style")
    assert not (tmp_path / "run").exists()


def _cli(cmd: list[str], *args: str) -> subprocess.Popen:
    return subprocess.Popen([*cmd, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_style_round_trip_and_bad_input_through_the_cli(runs, tmp_path, clips, motion_cli):
    from flowkit_motion.data import load_samples

    good = tmp_path / "elderly.npz"
    bad_out = {k: tmp_path / f"{k}.npz" for k in ("guided_none", "style_action", "nan", "neg", "unknown")}
    # the processes run side by side: each pays the interpreter start once
    procs = {
        "good": _cli(
            motion_cli,
            "sample",
            "--run",
            str(runs["action+style"]),
            "--n",
            "3",
            "--label",
            "walk",
            "--style",
            "elderly",
            "--guidance",
            "2",
            "--steps",
            "3",
            "--no-progress",
            "--out",
            str(good),
        ),
        "guided_none": _cli(
            motion_cli,
            "sample",
            "--run",
            str(runs["none"]),
            "--n",
            "2",
            "--guidance",
            "2",
            "--out",
            str(bad_out["guided_none"]),
        ),
        "style_action": _cli(
            motion_cli,
            "sample",
            "--run",
            str(runs["action"]),
            "--n",
            "2",
            "--style",
            "elderly",
            "--out",
            str(bad_out["style_action"]),
        ),
        "nan": _cli(
            motion_cli,
            "sample",
            "--run",
            str(runs["action"]),
            "--n",
            "2",
            "--guidance",
            "nan",
            "--out",
            str(bad_out["nan"]),
        ),
        "neg": _cli(
            motion_cli,
            "sample",
            "--run",
            str(runs["action"]),
            "--n",
            "2",
            "--guidance",
            "-1",
            "--out",
            str(bad_out["neg"]),
        ),
        "unknown": _cli(
            motion_cli,
            "sample",
            "--run",
            str(runs["action+style"]),
            "--n",
            "2",
            "--style",
            "sleepy",
            "--out",
            str(bad_out["unknown"]),
        ),
    }
    done = {k: (p.wait(timeout=300), *p.communicate()) for k, p in procs.items()}
    code, out, err = done["good"]
    assert code == 0, err
    s = load_samples(good)
    assert s.styles.tolist() == [clips.style_names.index("elderly")] * 3 and s.style_names == clips.style_names
    assert s.labels.tolist() == [0, 0, 0]
    expect = {
        "guided_none": r"--guidance: run .* is unconditional \(data.cond = 'none'\).*valid: omit it",
        "style_action": r"--style: run .* was trained without styles \(data.cond = 'action'\)",
        "nan": r"--guidance must be a finite number >= 0",
        "neg": r"--guidance must be a finite number >= 0",
        "unknown": r"unknown style 'sleepy'.*valid styles: active, elderly",
    }
    import re

    for key, pattern in expect.items():
        code, out, err = done[key]
        assert code == 2, (key, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and re.search(pattern, lines[0]), (key, err)
        assert not bad_out[key].exists()
