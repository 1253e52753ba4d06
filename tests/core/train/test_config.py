from __future__ import annotations

import pytest

from flowkit.train import TrainConfig
from flowkit.train.schedule import lr_factor


@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_round_trip_through_files(tmp_path, suffix):
    cfg = TrainConfig(
        epochs=500,
        batch_size=128,
        lr=1e-2,
        lr_schedule="step",
        grad_clip=1.0,
        best_metric="loss",
        betas=(0.8, 0.95),
        progress=False,
    )
    path = cfg.save(tmp_path / f"c{suffix}")
    assert TrainConfig.load(path) == cfg
    assert not list(tmp_path.glob(".*tmp"))


def test_toml_section_and_unknown_key(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[train]\nmax_steps = 5\nlrr = 0.1\n")
    with pytest.raises(ValueError, match=r"c\.toml.*lrr"):
        TrainConfig.load(p, section="train")
    p.write_text("[train]\nmax_steps = 5\n")
    assert TrainConfig.load(p, section="train").max_steps == 5


@pytest.mark.parametrize(
    "kw, name",
    [
        ({"batch_size": 0}, "batch_size"),
        ({"lr": -1.0}, "lr"),
        ({"ema_decay": 1.0}, "ema_decay"),
        ({"device": "tpu"}, "device"),
        ({"lr_schedule": "linear"}, "lr_schedule"),
        ({"keep_last": 0}, "keep_last"),
    ],
)
def test_bad_values_name_the_field(kw, name):
    with pytest.raises(ValueError, match=name):
        TrainConfig(**kw)


def test_wrong_type_is_type_error():
    with pytest.raises(TypeError, match="max_steps"):
        TrainConfig(max_steps=2.5)


def test_needs_a_length():
    with pytest.raises(ValueError, match="max_steps or epochs"):
        TrainConfig().total_steps(10)
    assert TrainConfig(epochs=3, max_steps=100).total_steps(10) == 30
    assert TrainConfig(epochs=30, max_steps=100).total_steps(10) == 100


def test_paper_step_decay_and_cosine_closed_forms():
    step = TrainConfig(lr_schedule="step")  # x0.98 every 10 epochs
    for epoch in (0, 9, 10, 19, 20, 499):
        assert lr_factor(step, 0, epoch, 1) == pytest.approx(0.98 ** (epoch // 10))
    cos = TrainConfig(lr_schedule="cosine", lr=1.0, lr_min=0.1, warmup_steps=10)
    assert lr_factor(cos, 0, 0, 110) == pytest.approx(0.1)  # warm-up 1/10
    assert lr_factor(cos, 10, 0, 110) == pytest.approx(1.0)
    assert lr_factor(cos, 60, 0, 110) == pytest.approx(0.55)  # half way: (1 + 0.1) / 2
    assert lr_factor(cos, 110, 0, 110) == pytest.approx(0.1)
