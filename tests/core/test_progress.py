"""Progress lines where stdout is not a terminal: a real training in a child process
whose stdout is a pipe, and the line format against the clock."""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
import textwrap
import time

import pytest

from flowkit.progress import ENV_EVERY, Progress, interval_s, lines_wanted, track

TRAIN = textwrap.dedent(
    """
    import time, torch
    from flowkit.train import TrainConfig, Trainer

    torch.set_num_threads(1)
    net = torch.nn.Linear(4, 4)
    x = torch.randn(256, 4)

    def slow_mse(model, batch, g):  # 10 ms a step: 60 steps last 0.6 s
        time.sleep(0.01)
        return ((model(batch) - batch) ** 2).mean()

    cfg = TrainConfig(max_steps=60, batch_size=16, device="cpu", log_every=5)
    Trainer(net, slow_mse, x, cfg, stage="tiny stage").fit()
    print("fit: done")
    """
)
LINE = re.compile(
    r"^\[progress\] tiny stage: step (\d+)/60 \((\d+)%\), ([0-9.]+) step/s, (ETA \d+s|done in \d+s)(, loss [0-9.e-]+)?$"
)


def _train(every: str) -> subprocess.CompletedProcess:
    env = {**os.environ, ENV_EVERY: every}
    return subprocess.run(
        [sys.executable, "-c", TRAIN], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=120
    )


def test_a_training_whose_stdout_is_a_pipe_prints_stage_step_rate_and_eta_lines():
    out = _train("0.1")
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("[progress]")]
    assert len(lines) >= 3, out.stdout  # ~0.6 s of training at one line per 0.1 s
    for ln in lines:
        assert LINE.match(ln), ln
    steps = [int(LINE.match(ln).group(1)) for ln in lines]
    assert steps == sorted(steps) and steps[-1] == 60
    assert lines[-1].split(", ")[2].startswith("done in") and "ETA" in lines[0]
    rate = float(LINE.match(lines[-1]).group(3))
    assert 20 < rate < 110  # 10 ms of sleep a step bounds it above by 100 step/s
    assert "loss" in lines[-1]
    assert "\r" not in out.stdout and "\r" not in out.stderr  # no tqdm bar in a log


def test_a_stage_shorter_than_the_interval_prints_nothing_and_off_silences_the_lines():
    for every in ("30", "off"):
        out = _train(every)
        assert out.returncode == 0, out.stderr
        assert "[progress]" not in out.stdout and "fit: done" in out.stdout


def test_line_rate_and_eta_follow_the_clock():
    stream = io.StringIO()
    p = Progress("wait", 10, unit="batch", every_s=0.0, stream=stream, enabled=True)
    time.sleep(0.2)
    p.update(2)
    first = stream.getvalue().strip()
    rate = float(re.search(r", ([0-9.]+) batch/s", first).group(1))
    eta = int(re.search(r"ETA (\d+)s", first).group(1))
    assert 5 < rate <= 10.5  # 2 batches in a little over 0.2 s
    assert eta == round(8 / rate)
    p.close()
    assert stream.getvalue().splitlines()[-1].startswith("[progress] wait: batch 2/10 (20%)")


def test_track_yields_every_item_and_prints_on_a_pipe_only(monkeypatch, capsys):
    monkeypatch.setenv(ENV_EVERY, "0")  # a line at every item
    assert list(track(iter(range(4)), "n", total=4, bar=False)) == list(range(4))
    printed = capsys.readouterr().out.splitlines()  # pytest's captured stdout is no terminal
    assert [ln.split(", ")[0] for ln in printed] == [f"[progress] n: step {i}/4 ({25 * i}%)" for i in (1, 2, 3, 4, 4)]
    assert list(track(range(3), "quiet", progress=False)) == [0, 1, 2] and capsys.readouterr().out == ""
    assert not lines_wanted(False) and lines_wanted(None, io.StringIO())

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    assert not lines_wanted(None, Terminal())


@pytest.mark.parametrize("value", ["soon", "-1", "nan"])
def test_a_bad_interval_names_the_variable(monkeypatch, value):
    monkeypatch.setenv(ENV_EVERY, value)
    with pytest.raises(ValueError, match=ENV_EVERY):
        interval_s()
