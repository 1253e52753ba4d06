"""metrics.csv: what the Trainer logs, one row per logged step, header once, no repeats on resume."""

from __future__ import annotations

import json
import math

import pytest
from helpers import IdentityCoupler, cfg, fm_objective, tiny_data, tiny_model

from flowkit.train import Trainer
from flowkit.train.metrics_csv import MetricsCSV, read_metrics_csv


def _fit(run_dir, resume=False, **kw):
    trainer = Trainer(tiny_model(), fm_objective, tiny_data(), cfg(**kw), coupler=IdentityCoupler(), run_dir=run_dir)
    return trainer.fit(resume=resume)


def _jsonl(run_dir):
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def test_trainer_csv_matches_the_json_log_row_for_row(tmp_path):
    _fit(tmp_path, max_steps=12, log_every=3, checkpoint_every=6)
    text = (tmp_path / "metrics.csv").read_text()
    assert text.count("step,") == 1 and text.endswith("\n")
    cols = read_metrics_csv(tmp_path / "metrics.csv")
    records = _jsonl(tmp_path)
    assert cols["step"] == [3.0, 6.0, 9.0, 12.0] == [r["step"] for r in records]
    for key in ("lr", "loss", "t_mean", "epoch"):
        assert cols[key] == pytest.approx([r[key] for r in records], rel=1e-12), key


def test_resume_after_a_kill_drops_rows_past_the_checkpoint_and_a_torn_line(tmp_path):
    _fit(tmp_path, max_steps=12, log_every=2, checkpoint_every=6)
    path = tmp_path / "metrics.csv"
    ref = read_metrics_csv(path)
    # what a kill after step 12's checkpoint leaves when the run goes on to 20: rows past
    # the last checkpoint and a half-written line
    width = len(path.read_text().splitlines()[0].split(","))
    with open(path, "a") as f:
        f.write("14" + ",0.5" * (width - 1) + "\n" + "16,0.0")
    _fit(tmp_path, resume=True, max_steps=20, log_every=2, checkpoint_every=6)
    cols = read_metrics_csv(path)
    assert cols["step"] == [float(s) for s in range(2, 21, 2)]
    assert path.read_text().count("step,") == 1
    assert cols["loss"][:6] == ref["loss"]
    assert cols["loss"][6] != 0.5  # step 14 was logged again by the resumed run
    assert [r["step"] for r in _jsonl(tmp_path)] == list(range(2, 21, 2))


def test_a_new_metric_widens_the_header_and_missing_cells_stay_empty(tmp_path):
    path = tmp_path / "metrics.csv"
    log = MetricsCSV(path, last_step=0)
    log.write({"step": 1, "loss": 2.0})
    log.write({"step": 2, "loss": 1.0, "grad_norm": float("inf")})
    log.write({"step": 3, "loss": float("nan")})
    log.close()
    assert path.read_text().splitlines() == ["step,loss,grad_norm", "1,2.0,", "2,1.0,inf", "3,nan,"]
    cols = read_metrics_csv(path)
    assert math.isnan(cols["grad_norm"][0]) and cols["grad_norm"][1] == math.inf and math.isnan(cols["loss"][2])


def test_reader_names_file_and_line_of_a_bad_row(tmp_path):
    path = tmp_path / "metrics.csv"
    path.write_text("step,loss\n1,0.5\n2,abc\n")
    with pytest.raises(ValueError, match=r"metrics.csv: line 3: column 'loss'"):
        read_metrics_csv(path)
    with pytest.raises(FileNotFoundError, match="nothing.csv"):
        read_metrics_csv(tmp_path / "nothing.csv")
