"""The 2-D toy benchmark: its metrics against closed forms / brute force, data, and a smoke run."""

from __future__ import annotations

import argparse
import itertools
import json
import math

import pytest
import torch

import flowkit
from flowkit.bench import toy2d, toy2d_cli
from flowkit.bench.data2d import sample_8gaussians, sample_moons, sample_normal
from flowkit.bench.flowmetrics import straightness, wasserstein2
from flowkit.cli import main


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny networks gain nothing from threads, and on a busy machine OpenMP threads that
    wait for each other made one 60-step test 27x slower (measured: 1.4 s vs 37 s)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_w2_matches_brute_force_over_all_permutations():
    gen = torch.Generator().manual_seed(3)
    for _ in range(5):
        x, y = torch.randn(6, 2, generator=gen), torch.randn(6, 2, generator=gen) * 2 + 1
        xd, yd = x.double(), y.double()
        cost = ((xd[:, None] - yd[None]) ** 2).sum(-1)
        best = min(sum(cost[i, p[i]].item() for i in range(6)) for p in itertools.permutations(range(6)))
        assert wasserstein2(x, y) == pytest.approx(math.sqrt(best / 6), rel=1e-12)


def test_w2_closed_forms():
    x = torch.randn(300, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert wasserstein2(x, x[torch.randperm(300)]) == 0.0
    # a translation moves every point by the same vector: W2 = its length
    assert wasserstein2(x, x + torch.tensor([3.0, -4.0], dtype=torch.float64)) == pytest.approx(5.0, rel=1e-12)
    with pytest.raises(ValueError, match="same shape"):
        wasserstein2(x, x[:10])
    with pytest.raises(ValueError, match="NaN"):
        wasserstein2(x, torch.full_like(x, float("nan")))


def test_straightness_zero_for_straight_flow_and_closed_form_for_curved():
    z1 = torch.randn(400, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    s, traj = straightness(lambda z, t, cond=None: torch.ones_like(z) * 2.0, z1, steps=10)
    assert s == pytest.approx(0.0, abs=1e-20) and traj.shape == (11, 400, 2)
    # v = z: z_t = z1 e^{t-1}; S = E|z1|^2 * int_0^1 (1 - e^{-1} - e^{t-1})^2 dt
    a = 1 - math.exp(-1)
    integral = a**2 - 2 * a * (1 - math.exp(-1)) + (1 - math.exp(-2)) / 2
    expected = float(z1.pow(2).sum(-1).mean()) * integral
    s, _ = straightness(lambda z, t, cond=None: z, z1, steps=2000)
    assert s == pytest.approx(expected, rel=2e-3)


def test_toy_data_seeded_and_shaped():
    for fn in (sample_normal, sample_8gaussians, sample_moons):
        a = fn(500, torch.Generator().manual_seed(7))
        b = fn(500, torch.Generator().manual_seed(7))
        assert a.shape == (500, 2) and torch.equal(a, b)
        with pytest.raises(ValueError, match="n"):
            fn(0, None)
    g = sample_8gaussians(20_000, torch.Generator().manual_seed(0))
    radius = g.norm(dim=1)
    assert radius.mean().item() == pytest.approx(5.0, abs=0.05)
    angles = torch.atan2(g[:, 1], g[:, 0]) / (math.pi / 4)
    # mass sits around the 8 centres (angular std ~0.08 in units of pi/4; uniform angles: 50% within 0.25)
    assert ((angles - angles.round()).abs() < 0.25).float().mean().item() > 0.99
    m = sample_moons(20_000, torch.Generator().manual_seed(0))
    # sklearn's moons have mean (0.5, 0.25); times 3 minus 1 gives (0.5, -0.25)
    assert m.mean(0).tolist() == pytest.approx([0.5, -0.25], abs=0.05)
    n = sample_normal(20_000, torch.Generator().manual_seed(0))
    torch.testing.assert_close(torch.cov(n.T), torch.eye(2), atol=0.03, rtol=0)


def test_quick_run_writes_table_json_and_pngs(tmp_path):
    cfg = toy2d.Config(**toy2d.QUICK, tasks=["normal-to-8gaussians"], couplers=["random", "exact_ot"], torchcfm=False)
    cfg.steps = 30
    rows = toy2d.run(cfg, tmp_path, log=lambda _: None)
    assert [r["method"] for r in rows] == ["fm-random", "fm-exact_ot", "dsdfm"]
    report = json.loads((tmp_path / "results.json").read_text())
    assert report["rows"] == json.loads(json.dumps(rows))
    for row in rows:
        s = row["samplers"]
        assert {"euler-1", "euler-10", "dopri5"} <= set(s)
        assert s["euler-1"]["nfe"] == 1 and s["euler-10"]["nfe"] == 10 and s["dopri5"]["nfe"] > 10
        assert all(v["w2"] > 0 and math.isfinite(v["w2"]) for v in s.values())
        assert row["straightness"] >= 0 and row["train_s"] > 0
    assert rows[1]["pair_gap"] == pytest.approx(0.0, abs=1e-9) and rows[0]["pair_gap"] > 0.1
    table = (tmp_path / "results.md").read_text()
    assert table.count("| normal-to-8gaussians |") == 3 and "W2 euler-1" in table
    for method in ("fm-random", "fm-exact_ot", "dsdfm"):
        png = tmp_path / f"trajectories_{method}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob(".*tmp*"))  # no temp files left behind


def test_toy2d_checks_options(tmp_path):
    with pytest.raises(ValueError, match="task"):
        toy2d.Config(tasks=["moons->normal"]).check()
    with pytest.raises(ValueError, match="steps"):
        toy2d.Config(steps=0).check()
    with pytest.raises(KeyError, match="exact_ot"):
        toy2d.run(toy2d.Config(**toy2d.QUICK, couplers=["exact-ot"], torchcfm=False), tmp_path, log=lambda _: None)


def test_task_names_are_shell_safe_and_unknown_ones_are_named(capsys):
    assert all(set(name) <= set("abcdefghijklmnopqrstuvwxyz0123456789-") for name in toy2d.TASKS)
    with pytest.raises(ValueError, match=r"unknown task 'normal->8gaussians'; did you mean 'normal-to-8gaussians'\?"):
        toy2d.Config(tasks=["normal->8gaussians", "8gaussians-to-moons"]).check()
    parser = argparse.ArgumentParser()
    toy2d_cli.add_arguments(parser)
    args = parser.parse_args(["--tasks", "8gaussians-to-moons"])
    assert toy2d_cli.config_from_args(args).tasks == ["8gaussians-to-moons"]
    with pytest.raises(SystemExit):
        parser.parse_args(["--tasks", "moons-to-normal"])
    assert "unknown task 'moons-to-normal'" in capsys.readouterr().err


def test_flow_sampler_columns_come_from_the_fit_declarations():
    names = [name for _, name, _ in toy2d.sampler_configs("normal-to-8gaussians")]
    assert (
        "vp_sde" not in names and "ve_sde" not in names and {"euler", "adaptive", "divsde", "drift_sde"} <= set(names)
    )


def test_torchcfm_absence_is_reported(monkeypatch):
    import sys

    # None in sys.modules is Python's documented way to make an import fail
    monkeypatch.setitem(sys.modules, "torchcfm", None)
    monkeypatch.setitem(sys.modules, "torchcfm.conditional_flow_matching", None)
    ok, reason = toy2d.torchcfm_available()
    assert not ok and "pip install --no-deps torchcfm pot" in reason


@pytest.mark.slow
def test_cli_quick_run_with_every_coupler_and_torchcfm(tmp_path, capsys):
    assert main(["toy2d", "--quick", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "results.json").read_text())
    methods = {r["method"] for r in report["rows"]}
    from flowkit import couplers

    assert {f"fm-{n}" for n in couplers.names()} | {"dsdfm"} <= methods
    ok, _ = toy2d.torchcfm_available()
    assert ("torchcfm-exact-ot" in methods) == ok
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize("mode", ["thread", "process"])
def test_prefetched_toy_batches_equal_the_inline_ones_and_are_optimally_paired(mode):
    from flowkit.train.data import Position, close_stream, stream_batches

    exact = flowkit.couplers.build("exact_ot")
    stream = toy2d.ToyStream("8gaussians-to-moons", batch=32, seed=3, steps=4, coupler=exact)
    inline = [stream.build(i // 4, i % 4) for i in range(6)]  # runs past one "epoch" of 4 steps
    it = stream_batches(stream, Position(), mode, workers=1, seed=3)
    try:
        built = [next(it) for _ in range(6)]
    finally:
        close_stream(it)
    for (a0, a1), (b0, b1) in zip(inline, built):
        assert torch.equal(a0, b0) and torch.equal(a1, b1)
    raw0, raw1 = toy2d.ToyStream("8gaussians-to-moons", batch=32, seed=3, steps=4).build(0, 1)
    assert torch.equal(raw0, inline[1][0])
    assert float((raw0 - inline[1][1]).pow(2).sum()) < float((raw0 - raw1).pow(2).sum())  # paired, not the draw order
    assert not torch.equal(inline[0][0], inline[1][0])  # each step draws afresh


def test_toy2d_prefetch_option_is_checked_and_inline_gives_the_same_training(spinning_cores):
    with pytest.raises(ValueError, match="prefetch must be one of auto, inline, thread, process, got 'fork'"):
        toy2d.Config(prefetch="fork").check()
    # auto reads this machine: with every core spinning in another process it couples inline
    import os

    spinning_cores(len(os.sched_getaffinity(0)))
    mode, why = toy2d.resolve_prefetch("auto")
    assert mode == "inline" and why.startswith("auto: "), why
    assert toy2d.resolve_prefetch("thread") == ("thread", "asked for")
    cfg = toy2d.Config(**{**toy2d.QUICK, "steps": 20}).check()
    losses = {}
    for mode in ("inline", "process"):
        cfg.prefetch = mode
        model, timing = toy2d.train_flowkit("8gaussians-to-moons", "exact_ot", 0.0, cfg, seed=0)
        losses[mode] = (timing["final_loss"], [p.detach().clone() for p in model.parameters()])
    assert losses["inline"][0] == losses["process"][0]
    assert all(torch.equal(a, b) for a, b in zip(losses["inline"][1], losses["process"][1]))
