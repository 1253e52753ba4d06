"""benchmarks/run_ablation.py in miniature: the tiny profile end to end on real Bandai-Namco-2 clips.

The slow fixture trains the tiny DSDFM run (VQ-VAE + stage 2, 12 clips per action) and
measures four rows; the tests then check the written tables / JSON / plots, that a rerun
skips the finished rows, that ``--only`` restricts the run, and that bad names fail
clearly. The tiny models are not meant to be good; only the DivSDE displacement is
checked against a number (the notes' independent numpy measurement of Algorithm 1).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from flowkit.registry import BUILTIN, Entry
from flowkit_motion.ablation.measure import plan_digest
from flowkit_motion.ablation.plausibility_report import plausibility_table
from flowkit_motion.ablation.runner import main, run_ablation
from flowkit_motion.ablation.spec import SCALES, build_plan, select_rows
from flowkit_motion.data import MotionSamples, load_dataset
from flowkit_motion.eval.plausibility_table import plausibility_rows

ONLY = "t3-dsdfm-s10,cond-derode1,eta-0.1,eta-1"
IDS = ["t3-dsdfm-s10", "cond-derode1", "eta-0.1", "eta-1"]


@pytest.fixture(scope="module")
def tiny(shared_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("ablation")
    summary = run_ablation("tiny", out, only=ONLY, progress=False, log=lambda m: None)
    return out, summary


# ---------------------------------------------------------------- fast: plan and arguments
def test_unknown_sampler_errors_clearly(tmp_path, capsys):
    rc = main(["--profile", "tiny", "--out", str(tmp_path), "--samplers", "divsde,no_such_sampler"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "unknown sampler 'no_such_sampler'" in err and "available: " in err and "divsde" in err
    assert not (tmp_path / "rows").exists()  # nothing was started


def test_only_matching_nothing_errors_clearly(tmp_path, capsys):
    rc = main(["--scale", "tiny", "--out", str(tmp_path), "--only", "t3-*,nosuch-row"])
    err = capsys.readouterr().err
    assert rc == 2 and "'nosuch-row' matches no row" in err and "groups:" in err


def test_only_selects_ids_groups_and_globs():
    _, rows = build_plan(SCALES["tiny"])
    assert [r.id for r in select_rows(rows, "eta")] == ["eta-0", "eta-0.1", "eta-0.5", "eta-1"]
    assert [r.id for r in select_rows(rows, "t3-*-s10")] == ["t3-dsdfm-s10", "t3-vpsde-s10", "t3-vesde-s10"]
    # run order is kept and duplicates are dropped
    assert [r.id for r in select_rows(rows, "eta-1,cond-derode1,eta-1")] == ["cond-derode1", "eta-1"]
    assert len(select_rows(rows, None)) == len(rows)


def test_named_samplers_join_the_steps_ablation():
    _, rows = build_plan(SCALES["tiny"], ["divsde", "drift_sde", "vp_sde"])
    steps = {r.id: r for r in select_rows(rows, "steps")}
    assert {"steps-drift_sde-s1", "steps-drift_sde-s10", "steps-vp_sde-s2"} <= set(steps)
    assert not any(k.startswith("steps-euler") for k in steps)  # only the named ones
    assert steps["steps-vp_sde-s2"].training == "vpsde"  # a score sampler integrates its score model
    assert steps["steps-drift_sde-s1"].training == "dsdfm"


def test_all_stage2_methods_share_one_stage1_and_one_network_size():
    from flowkit_motion.ablation.spec import BASE_TRAINING
    from flowkit_motion.method.config import load_config

    trainings, _ = build_plan(SCALES["cpu-quick"])
    assert BASE_TRAINING in trainings
    cfgs = [
        load_config(t.config, profile="cpu-quick", overrides=list(t.overrides), cond=t.cond) for t in trainings.values()
    ]
    assert len({json.dumps(c["stage2"]["drift"], sort_keys=True) for c in cfgs}) == 1
    assert len({json.dumps(c["stage2"]["train"], sort_keys=True) for c in cfgs}) == 1
    assert len({json.dumps(c["stage1"], sort_keys=True) for c in cfgs}) == 1


def test_measurement_hash_tracks_what_the_row_depends_on():
    _, rows = build_plan(SCALES["tiny"])
    by = {r.id: r for r in rows}
    p = SCALES["tiny"]
    # same training + same sampler -> the same measurement, whatever the row id
    assert plan_digest(by["coupler-exact_ot"], "t", p) == plan_digest(by["cond-dsdfm"], "t", p)
    assert plan_digest(by["eta-0"], "t", p) != plan_digest(by["eta-0.1"], "t", p)
    assert plan_digest(by["cond-dsdfm"], "t", p) != plan_digest(by["cond-dsdfm"], "other-training", p)
    assert plan_digest(by["cond-dsdfm"], "t", p) != plan_digest(by["cond-dsdfm"], "t", SCALES["cpu-quick"])


def test_plausibility_table_sets_each_row_beside_real_and_reconstruction(shared_data):
    test, train = load_dataset("bandai-namco-2", split="test"), load_dataset("bandai-namco-2", split="train")
    x, y = test.windows(60, mode="random", rng=0)
    jitter = x + np.random.default_rng(0).normal(0, 0.01, x.shape).astype(np.float32)
    samples = MotionSamples(jitter, y, list(test.label_names), test.skeleton, test.fps)
    p = plausibility_rows(samples, test, train, name="cond-a", reconstruct=lambda v: v)
    rows = [
        {"id": "cond-a", "label": "A", "group": "cond", "plausibility": p},
        {"id": "cond-b", "label": "B", "group": "cond"},  # measured before plausibility existed
    ]
    lines = plausibility_table(rows).splitlines()
    assert lines[0].startswith("| Method | Skating (share) ↓ | Standing foot moving (share) ↓ | Jerk (m/s³) →")
    real, rec, a = lines[2].split(" | ")[1:], lines[3].split(" | ")[1:], lines[4].split(" | ")[1:]
    assert lines[2].startswith("| Real (test windows) |") and real == rec  # an identity reconstruction
    assert lines[4].startswith("| A |") and a != real and len(lines) == 7 and "1 rows measured without" in lines[6]
    assert plausibility_table(rows[1:]) == ""


# ---------------------------------------------------------------- slow: end to end
@pytest.mark.slow
def test_tables_json_and_plots_are_written(tiny):
    out, summary = tiny
    assert summary["computed"] == IDS and summary["skipped"] == []
    md = (out / "tables-tiny.md").read_text()
    for title in ("Table 3 analogue", "Table 2 analogue", "DivSDE eta"):
        assert title in md
    assert "paper, HumanAct12 (reference only)" in md and "| Real (test split) |" in md
    assert "| Reconstruction (VQ-VAE, not snapped) |" in md
    res = json.loads((out / "results-tiny.json").read_text())
    assert [r["id"] for r in res["rows"]] == IDS
    for r in res["rows"]:
        prov = r["provenance"]
        assert prov["profile"] == "tiny" and prov["seed"] == 0 and prov["device"].startswith("cpu")
        assert prov["commit"] and r["wall_s"] > 0
        assert r["timing"]["repeats"] == SCALES["tiny"].n // SCALES["tiny"].batch
        assert r["timing"]["inference_s"] > 0 and r["train"]["stage2_train_s"] > 0
        assert set(r["metrics"]) >= {"fid", "accuracy", "diversity", "multimodality"}
        assert set(r["reconstruction"]) == set(r["real"])  # stage 1 alone, on the Real row's windows
        assert list(r["plausibility"]["rows"]) == ["Real", "Reconstruction", r["id"]]
    assert "## Plausibility: foot skating, jerk, bone lengths" in md and "| Real (test windows) |" in md
    for name in ("fid_vs_steps.png", "fid_vs_time.png", "diversity_vs_eta.png"):
        assert (out / "plots-tiny" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_divsde_displacement_matches_the_algorithm_1_prediction(tiny):
    """Algorithm 1 contracts onto DerODE's estimate: std 0.025 * eta at 100 steps (notes, numpy)."""
    out, _ = tiny
    rows = {r["id"]: r for r in json.loads((out / "results-tiny.json").read_text())["rows"]}
    for rid, eta in (("eta-0.1", 0.1), ("eta-1", 1.0)):
        d = rows[rid]["displacement"]
        assert d["notes_prediction"] == pytest.approx(0.025 * eta)
        assert 0.6 * 0.025 * eta < d["latent_std"] < 1.5 * 0.025 * eta


@pytest.mark.slow
def test_rerun_skips_finished_rows_and_only_restricts(tiny):
    out, _ = tiny
    files = sorted((out / "rows").glob("*.json"))
    stamps = {f: f.stat().st_mtime_ns for f in files}
    again = run_ablation("tiny", out, only=ONLY, progress=False, log=lambda m: None)
    assert again["computed"] == [] and again["skipped"] == IDS
    assert {f: f.stat().st_mtime_ns for f in sorted((out / "rows").glob("*.json"))} == stamps
    # a row that is the same measurement as a finished one is copied, not recomputed
    one = run_ablation("tiny", out, only="steps-euler-s1", progress=False, log=lambda m: None)
    assert one["computed"] == [] and one["reused"] == ["steps-euler-s1"]
    res = json.loads((out / "results-tiny.json").read_text())
    assert {r["id"] for r in res["rows"]} == set(IDS) | {"steps-euler-s1"}
    assert "t3-vpsde-s10" in res["missing"]  # --only trained and measured nothing else
    assert sorted(p.name.split("-")[0] for p in (out / "runs").iterdir()) == ["dsdfm"]


def test_an_interrupted_training_is_not_reused(tmp_path):
    """train_run marks a run complete even when the trainer stopped on SIGINT; the ablation must not trust it."""
    from flowkit_motion.ablation.measure import Trainings
    from flowkit_motion.ablation.spec import TRAININGS

    tr = Trainings(tmp_path, SCALES["tiny"], clips=[None] * 120, device="cpu", progress=False, log=lambda m: None)
    t = TRAININGS["vpsde"]
    folder = tr.folder(t)
    assert folder.name.startswith("vpsde-") and not tr.is_complete(t)
    folder.mkdir(parents=True)
    (folder / "meta.json").write_text(json.dumps({"complete": True, "stage2": {"interrupted": True, "steps": 5}}))
    assert not tr.is_complete(t)
    (folder / "meta.json").write_text(json.dumps({"complete": True, "stage2": {"interrupted": False, "steps": 9}}))
    assert tr.is_complete(t)
    # the base run's hash is part of every other training's: a new VQ-VAE retrains them all
    other = Trainings(tmp_path, SCALES["tiny"], clips=[None] * 121, device="cpu", progress=False, log=lambda m: None)
    assert other.folder(t) != folder


def test_a_changed_vqvae_profile_retrains_everything(tmp_path, monkeypatch):
    """The configs only NAME the VQ-VAE profile; its settings live in profiles.py and must enter the hash."""
    import dataclasses

    from flowkit_motion.ablation.measure import Trainings
    from flowkit_motion.ablation.spec import TRAININGS
    from flowkit_motion.vqvae import presets as profiles

    def folders():
        tr = Trainings(tmp_path, SCALES["tiny"], clips=[None] * 120, device="cpu", progress=False, log=lambda m: None)
        return {k: tr.folder(TRAININGS[k]) for k in ("dsdfm", "vpsde")}

    before = folders()
    changed = dataclasses.replace(profiles.CPU_QUICK, model={**profiles.CPU_QUICK.model, "temporal": "gru"})
    monkeypatch.setitem(profiles.PRESETS._entries, "cpu-quick", Entry("cpu-quick", changed, BUILTIN))
    after = folders()
    assert all(after[k] != before[k] for k in before)


@pytest.mark.slow
def test_every_row_starts_each_batch_from_the_same_noise(tiny):
    """Per-batch generators pair the rows: DivSDE at eta 0 reproduces DerODE's one step on batch 1 too.

    With one generator shared across batches, batch 1's z1 would depend on how much noise the
    sampler drew in batch 0 (DivSDE draws every step, euler none) and the two would differ.
    """
    import torch

    from flowkit_motion.ablation.measure import batch_generator
    from flowkit_motion.method.pipeline import load

    out, _ = tiny
    pipe = load(next((out / "runs").glob("dsdfm-*")))
    B = SCALES["tiny"].batch
    labels = pipe.labels_for(2 * B, None)[B:]
    z = {}
    for name, sampler in (
        ("divsde", {"name": "divsde", "steps": 10, "eta": 0.0}),
        ("euler", {"name": "euler", "steps": 1}),
    ):
        z[name] = pipe.sample_latents(
            B, label=labels, sampler=sampler, seed=None, generator=batch_generator(0, 1), batch_size=B
        )[0]
    assert torch.allclose(z["divsde"], z["euler"], atol=1e-4)
    other = pipe.sample_latents(
        B, label=labels, sampler={"name": "euler", "steps": 1}, seed=None, generator=batch_generator(0, 2), batch_size=B
    )[0]
    assert not torch.allclose(other, z["euler"], atol=1e-2)


def test_rows_of_an_older_training_are_reported_stale_not_mixed_in(tmp_path):
    from flowkit_motion.ablation.runner import write_report
    from flowkit_motion.ablation.state import RowStore

    store = RowStore(tmp_path)
    store.put(
        {
            "id": "t3-dsdfm-s10",
            "group": "table3",
            "label": "DSDFM",
            "params": {},
            "hash": "0ld0ld0ld0ld",
            "provenance": {"profile": "tiny"},
        }
    )
    write_report(
        tmp_path, "tiny", {"t3-dsdfm-s10": "n3wn3wn3wn3w", "cond-dsdfm": "aaaaaaaaaaaa"}, ["t3-dsdfm-s10", "cond-dsdfm"]
    )
    res = json.loads((tmp_path / "results-tiny.json").read_text())
    assert res["rows"] == [] and res["stale"] == ["t3-dsdfm-s10"]
    assert res["missing"] == ["t3-dsdfm-s10", "cond-dsdfm"]
    assert "not shown: t3-dsdfm-s10" in (tmp_path / "tables-tiny.md").read_text()


@pytest.mark.slow
def test_long_takes_option_measures_rows_once_and_reports_them(tiny):
    out, _ = tiny
    one = run_ablation("tiny", out, only="t3-dsdfm-s10", progress=False, log=lambda m: None, long_takes=True)
    assert one["computed"] == [] and one["skipped"] == ["t3-dsdfm-s10"]  # the row itself is not redrawn
    (path,) = (out / "rows").glob("t3-dsdfm-s10*.json")
    rec = json.loads(path.read_text())
    lt = rec["long_takes"]
    # ten 3-s windows of one 30-s take for each of the ten actions
    assert lt["fid_windows"] == 10 * 10 and lt["inbetween_err_max_m"] < 1e-5 and lt["fid_long"] > 0
    # a ratio is inf where the tiny model does not skate at all inside its takes
    assert not any(np.isnan(v) for v in lt.values())
    report = (out / "tables-tiny.md").read_text()
    assert f"| {rec['label']} |" in report.split("## Long takes")[1]
    stamp = path.stat().st_mtime_ns
    run_ablation("tiny", out, only="t3-dsdfm-s10", progress=False, log=lambda m: None, long_takes=True)
    assert path.stat().st_mtime_ns == stamp  # measured once
    others = [json.loads(p.read_text()) for p in (out / "rows").glob("*.json") if p != path]
    assert others and not any("long_takes" in r for r in others)
