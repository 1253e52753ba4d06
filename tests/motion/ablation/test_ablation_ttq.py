"""The ablation's time-to-quality group: FID of EMA snapshots against stage-2 training seconds.

Fast: the threshold logic against a numpy reference on the snapshots of a real (small)
training, the plan (timed trainings = plain trainings + snapshots, on the base run's
latents) and the hashes (existing rows keep theirs), the table and plot. Slow: the
group end to end at the tiny scale on real Bandai-Namco-2 clips, and its resumption.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from flowkit_motion.ablation.measure import Trainings, plan_digest
from flowkit_motion.ablation.plots import write_plots
from flowkit_motion.ablation.report import tables_markdown, time_to_reach, ttq_table, ttq_thresholds
from flowkit_motion.ablation.runner import run_ablation
from flowkit_motion.ablation.spec import SCALES, TRAININGS, TTQ_GROUP, TTQ_METHODS, build_plan, select_rows


# ---------------------------------------------------------------- fast: threshold logic
@pytest.fixture(scope="module")
def regression_curve(tmp_path_factory):
    """A real curve: held-out MSE of every EMA snapshot of a small linear regression."""
    from flowkit.train import TrainConfig, Trainer
    from flowkit.train.hooks import EMASnapshots, load_snapshots

    folder = tmp_path_factory.mktemp("snaps")
    g = torch.Generator().manual_seed(0)
    w = torch.randn(4, 1, generator=g)
    x, x_test = torch.randn(256, 4, generator=g), torch.randn(128, 4, generator=g)

    def mse(model, batch, gen):
        return ((model(batch) - batch @ w) ** 2).mean()

    net = torch.nn.Linear(4, 1)
    cfg = TrainConfig(epochs=12, batch_size=32, lr=3e-3, device="cpu", progress=False, seed=0, ema_decay=0.9)
    Trainer(net, mse, x, cfg, hooks=[EMASnapshots(folder, every_epochs=1)]).fit()
    curve = []
    for s in load_snapshots(folder, weights=True):
        net.load_state_dict(s["ema"])
        with torch.no_grad():
            curve.append({"train_s": s["train_seconds"], "fid": float(((net(x_test) - x_test @ w) ** 2).mean())})
    return curve


def _reference(curve, threshold):
    fids = np.array([p["fid"] for p in curve])
    hit = np.flatnonzero(fids <= threshold)
    return None if hit.size == 0 else curve[int(hit[0])]["train_s"]


def test_time_to_reach_matches_a_numpy_reference_on_real_snapshots(regression_curve):
    curve = regression_curve
    fids = [p["fid"] for p in curve]
    assert len(curve) == 12 and fids[-1] < fids[0]  # it learned
    assert [p["train_s"] for p in curve] == sorted(p["train_s"] for p in curve)
    for threshold in (fids[0], *np.quantile(fids, [0.1, 0.5, 0.9]), min(fids), min(fids) * 0.99, fids[0] * 10):
        assert time_to_reach(curve, float(threshold)) == _reference(curve, threshold)
    assert time_to_reach(curve, min(fids) * 0.99) is None
    assert time_to_reach(curve, fids[0] * 10) == curve[0]["train_s"]


def test_a_non_finite_fid_never_reaches_a_threshold():
    curve = [{"train_s": 1.0, "fid": math.nan}, {"train_s": 2.0, "fid": math.inf}, {"train_s": 3.0, "fid": 2.0}]
    assert time_to_reach(curve, 5.0) == 3.0
    assert time_to_reach(curve[:2], 5.0) is None


def _row(method, curve, n=500):
    return {
        "id": f"ttq-{method}",
        "group": TTQ_GROUP,
        "label": TRAININGS[method].label,
        "params": {"method": method},
        "sampler": {"name": "euler", "steps": 100},
        "curve": curve,
        "final_fid": curve[-1]["fid"],
        "eval": {"n": n, "repeats": 1, "every_epochs": 3},
        "provenance": {"device": "cpu", "commit": "abc", "date": "2026-12-15T00:00:00Z", "seed": 0},
    }


def test_thresholds_are_vpsde_final_fid_and_twice_it_and_the_table_reports_them(regression_curve, tmp_path):
    fast = regression_curve
    # a slower method: the same curve, each point reached at twice the seconds
    slow = [{"train_s": 2 * p["train_s"], "fid": p["fid"]} for p in fast]
    never = [{"train_s": p["train_s"], "fid": fast[0]["fid"] * 3} for p in fast]
    rows = [_row("dsdfm", fast), _row("vpsde", slow), _row("vesde", never)]
    final = slow[-1]["fid"]
    assert ttq_thresholds(rows) == [("VPSDE final FID", final), ("2 x VPSDE final FID", 2 * final)]
    assert ttq_thresholds(rows[:1]) == []
    text, values = ttq_table(rows)
    seconds = values["seconds"]
    assert seconds["vpsde"]["VPSDE final FID"] == _reference(slow, final)
    assert seconds["dsdfm"]["VPSDE final FID"] == pytest.approx(seconds["vpsde"]["VPSDE final FID"] / 2)
    assert seconds["vesde"] == {"VPSDE final FID": None, "2 x VPSDE final FID": None}
    dsdfm_line = next(line for line in text.splitlines() if line.startswith("| DSDFM"))
    assert "| 0.50 |" in dsdfm_line  # half of VPSDE's time at its own final FID
    assert next(line for line in text.splitlines() if line.startswith("| VESDE")).count("not reached") == 2
    md, ratios = tables_markdown(rows, {"profile": "tiny"})
    assert "## Time to quality: FID against stage-2 training seconds" in md
    assert ratios["time_to_quality"]["thresholds"]["VPSDE final FID"] == final
    (path,) = write_plots(rows, tmp_path)
    assert path.name == "fid_vs_train_seconds.png" and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ---------------------------------------------------------------- fast: plan and hashes
def test_the_group_trains_every_method_again_with_snapshots_on_the_shared_latents(tmp_path):
    from flowkit_motion.method.config import load_config

    trainings, rows = build_plan(SCALES["cpu-quick"])
    ttq = select_rows(rows, TTQ_GROUP)
    assert [r.id for r in ttq] == [f"ttq-{m}" for m in TTQ_METHODS]
    for r in ttq:
        timed, plain = trainings[r.training], TRAININGS[r.params["method"]]
        assert timed.timed and not plain.timed and r.sampler == {}  # each method's own sampler
        same = [
            load_config(t.config, profile="cpu-quick", overrides=list(t.overrides), cond=t.cond) for t in (timed, plain)
        ]
        assert same[0] == same[1]
    tr = Trainings(tmp_path, SCALES["cpu-quick"], clips=[None] * 120, device="cpu", progress=False, log=lambda m: None)
    assert tr.digest(TRAININGS["dsdfm-timed"]) != tr.digest(TRAININGS["dsdfm"])
    other = Trainings(
        tmp_path,
        dataclasses.replace(SCALES["cpu-quick"], ttq_every_epochs=5),
        clips=[None] * 120,
        device="cpu",
        progress=False,
        log=lambda m: None,
    )
    assert other.digest(TRAININGS["vpsde-timed"]) != tr.digest(TRAININGS["vpsde-timed"])
    assert other.digest(TRAININGS["vpsde"]) == tr.digest(TRAININGS["vpsde"])  # plain trainings are not retrained


def test_curve_sizes_change_only_the_curves_hashes():
    p = SCALES["tiny"]
    q = dataclasses.replace(p, ttq_n=200)
    _, rows = build_plan(p)
    by = {r.id: r for r in rows}
    assert plan_digest(by["cond-dsdfm"], "t", p) == plan_digest(by["cond-dsdfm"], "t", q)
    assert plan_digest(by["ttq-dsdfm"], "t", p) != plan_digest(by["ttq-dsdfm"], "t", q)


# ---------------------------------------------------------------- slow: end to end
@pytest.mark.slow
def test_the_group_runs_end_to_end_and_resumes(shared_data, tmp_path):
    from flowkit.train.hooks import load_snapshots
    from flowkit_motion.method.pipeline import load
    from flowkit_motion.method.rundir import SNAPSHOTS_DIR

    summary = run_ablation("tiny", tmp_path, only=TTQ_GROUP, progress=False, log=lambda m: None)
    ids = [f"ttq-{m}" for m in TTQ_METHODS]
    assert summary["computed"] == ids
    res = json.loads((tmp_path / "results-tiny.json").read_text())
    rows = {r["id"]: r for r in res["rows"]}
    assert list(rows) == ids
    runs = {p.name.rsplit("-", 1)[0] for p in (tmp_path / "runs").iterdir()}
    assert runs == {"dsdfm"} | {f"{m}-timed" for m in TTQ_METHODS}  # the base run gives stage 1
    (base,) = [p for p in (tmp_path / "runs").iterdir() if p.name.rsplit("-", 1)[0] == "dsdfm"]
    epochs = 2  # the tiny profile's; one snapshot per epoch
    for r in rows.values():
        curve = r["curve"]
        assert [p["epoch"] for p in curve] == [float(e) for e in range(1, epochs + 1)]
        assert 0 < curve[0]["train_s"] < curve[-1]["train_s"]
        assert all(math.isfinite(p["fid"]) and p["fid"] > 0 for p in curve)
        assert r["eval"]["n"] == SCALES["tiny"].ttq_n and r["final_fid"] == curve[-1]["fid"]
        # the clock the curve carries is the trainer's own, recorded in the run
        meta = json.loads((Path(r["run_dir"]) / "meta.json").read_text())
        # (the trainer stops its clock after shutting its coupling worker down, after the last snapshot)
        assert curve[-1]["train_s"] <= meta["stage2"]["train_seconds"] <= curve[-1]["train_s"] + 1.0
        assert Path(meta["stage1"]["copied_from"]) == base.resolve()
    # the last snapshot is the run's final EMA network
    pipe = load(rows["ttq-vpsde"]["run_dir"])
    last = load_snapshots(pipe.run_dir / SNAPSHOTS_DIR, weights=True)[-1]["ema"]
    assert all(torch.equal(last[k], v) for k, v in pipe.model.state_dict().items())
    md = (tmp_path / "tables-tiny.md").read_text()
    assert "## Time to quality" in md and "VPSDE final FID" in md
    assert (tmp_path / "plots-tiny" / "fid_vs_train_seconds.png").read_bytes()[:4] == b"\x89PNG"
    again = run_ablation("tiny", tmp_path, only=TTQ_GROUP, progress=False, log=lambda m: None)
    assert again["computed"] == [] and again["skipped"] == ids
