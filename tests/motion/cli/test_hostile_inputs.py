"""Hostile and careless input files: caches heal themselves, poisoned weights are refused
without advice to run them, frame rates have bounds, view and render refuse inputs past
their documented size limits. Real files, the real command line in subprocesses.
"""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import sys
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from flowkit_motion.cli.view import MAX_PAGE_VALUES
from flowkit_motion.data import load_samples, read_bvh, save_samples
from flowkit_motion.data.cache import atomic_save_npz, load_cached_npz
from flowkit_motion.eval.registry import cached_path, load_evaluator

ROOT = Path(__file__).resolve().parents[3]
FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
OLD_RUN = FIXTURES / "run-0dda51c-tiny"
SAMPLES = FIXTURES / "run-0dda51c-tiny-samples.npz"
SHIPPED_ACTION = ROOT / "flowkit_motion" / "pretrained" / "bandai-namco-2" / "evaluators" / "action.pt"


def motion(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1", FLOWKIT_THREADS="1")
    env.pop("FLOWKIT_DEBUG", None)
    return subprocess.run(
        [sys.executable, "-m", "flowkit_motion", *args], capture_output=True, text=True, timeout=300, env=env, cwd=ROOT
    )


def one_line(proc: subprocess.CompletedProcess, code: int, *needles: str) -> str:
    err = proc.stderr.strip().splitlines()
    err = [line for line in err if "records no checksums" not in line]  # the old fixture's note
    assert proc.returncode == code, (proc.returncode, proc.stderr[-2000:])
    assert len(err) == 1 and "Traceback" not in err[0], err
    for needle in needles:
        assert needle in err[0], (needle, err[0])
    return err[0]


def test_a_truncated_or_object_array_cache_heals_with_one_warning(tmp_path):
    path = tmp_path / "eval-features" / "ev-test-abc.npz"
    atomic_save_npz(path, features=np.ones((4, 3), np.float32), logits=np.zeros((4, 2)), labels=np.arange(4))
    assert load_cached_npz(path, ("features", "logits", "labels"))["labels"].tolist() == [0, 1, 2, 3]
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # a killed copy, a full disk
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert load_cached_npz(path, ("features", "logits", "labels")) is None
    assert len(caught) == 1 and str(path) in str(caught[0].message)
    np.savez(path, features=np.array([object()], dtype=object), logits=np.zeros(1), labels=np.zeros(1))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert load_cached_npz(path, ("features", "logits", "labels")) is None
    assert len(caught) == 1 and str(path) in str(caught[0].message) and "pickle" in str(caught[0].message)
    assert load_cached_npz(tmp_path / "absent.npz", ("features",)) is None


class _Payload:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_poisoned_weights_file_is_refused_without_the_advice_to_load_it_anyway(tmp_path):
    run = tmp_path / "run"
    shutil.copytree(OLD_RUN, run)
    marker = tmp_path / "code-ran"
    torch.save({"latent_shape": [15, 16], "x": _Payload(marker)}, run / "stage2" / "model.pt")
    line = one_line(
        motion("sample", "--run", str(run), "--n", "1", "--out", str(tmp_path / "s.npz"), "--no-progress"),
        1,  # a corrupt file (docs/training.md), with or without digests in meta.json
        "model.pt",
        "Python objects",
    )
    assert "weights_only" not in line and "False" not in line, line
    assert not marker.exists() and not (tmp_path / "s.npz").exists()
    # a poisoned evaluator file: the same refusal, the same exit code
    evaluator = tmp_path / "ev.pt"
    torch.save({"format": "x", "x": _Payload(marker)}, evaluator)
    line = one_line(
        motion("evaluate", "--samples", str(SAMPLES), "--evaluator", str(evaluator), "--out", str(tmp_path / "r")),
        1,
        "ev.pt",
        "Python objects",
    )
    assert "weights_only" not in line and not marker.exists() and not (tmp_path / "r.json").exists()


def test_frame_rates_have_bounds(tmp_path):
    s = load_samples(SAMPLES)
    for fps in (1e-300, 0.0, float("inf"), 1e9):
        with pytest.raises(ValueError, match="fps: expected a frame rate in"):
            save_samples(tmp_path / "x.npz", s.positions, s.labels, s.label_names, s.skeleton, fps)
    bvh = tmp_path / "tiny.bvh"
    bvh.write_text(
        "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 3 Xposition Yposition Zposition\n"
        "  End Site\n  {\n    OFFSET 0 1 0\n  }\n}\nMOTION\nFrames: 1\nFrame Time: 1e-300\n0 0 0\n"
    )
    with pytest.raises(ValueError, match=r"tiny\.bvh.*Frame Time must be in"):
        read_bvh(bvh)
    one_line(motion("render", str(SAMPLES), "--out", str(tmp_path / "r.gif"), "--fps", "1e-300"), 2, "--fps")
    assert not (tmp_path / "r.gif").exists()


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


def _sample_file(path: Path, **members: bytes) -> None:
    """A sample file whose named members are the given .npy bytes (other fields real)."""
    with np.load(SAMPLES) as z:
        fields = {k: _npy(z[k]) for k in z.files}
    fields.update(members)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for k, v in fields.items():
            zf.writestr(f"{k}.npy", v)


def test_view_and_render_refuse_inputs_over_their_size_limits(tmp_path):
    # 60,000 motions declared in a file of a few kB: refused from the header alone
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f4", "fortran_order": False, "shape": (60_000, 60, 21, 3)})
    bomb = tmp_path / "bomb.npz"
    _sample_file(bomb, positions=header.getvalue())
    assert bomb.stat().st_size < 10_000
    one_line(motion("view", str(bomb), "--out", str(tmp_path / "p.html")), 2, "bomb.npz", "page limit")
    one_line(motion("render", str(bomb), "--out", str(tmp_path / "r.gif")), 2, "bomb.npz")
    # a real file of zero motions just over the page limit (a few MB compressed): --n makes it fit
    n = MAX_PAGE_VALUES // (60 * 21 * 3) + 1_000
    big = tmp_path / "zeros.npz"
    _sample_file(big, positions=_npy(np.zeros((n, 60, 21, 3), np.float32)), labels=_npy(np.zeros(n, np.int64)))
    one_line(motion("view", str(big), "--out", str(tmp_path / "p.html")), 2, "page limit", "--n")
    assert not (tmp_path / "p.html").exists()
    proc = motion("view", str(big), "--n", "16", "--out", str(tmp_path / "ok.html"))
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_a_one_line_bvh_is_refused_at_its_first_long_line(tmp_path):
    hierarchy = (
        "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 3 Xposition Yposition Zposition\n"
        "  End Site\n  {\n    OFFSET 0 1 0\n  }\n}\nMOTION\nFrames: 100000\nFrame Time: 0.05\n"
    )
    numbers = "0.123456 " * 2_000_000  # 18 MB
    data = tmp_path / "data-on-one-line.bvh"
    data.write_text(hierarchy + numbers + "\n")
    with pytest.raises(ValueError, match=r"data-on-one-line\.bvh: line 14: a MOTION line longer than"):
        read_bvh(data)
    whole = tmp_path / "all-on-one-line.bvh"
    whole.write_text("HIERARCHY ROOT Hips { OFFSET 0 0 0 " + numbers)
    with pytest.raises(ValueError, match=r"all-on-one-line\.bvh: line 1: a HIERARCHY line longer than"):
        read_bvh(whole)


@pytest.mark.parametrize("damage", ["truncated", "object array"])
def test_a_damaged_dataset_cache_heals_with_one_warning(tmp_path, monkeypatch, shared_data, damage):
    from flowkit_motion.data import load_dataset

    monkeypatch.setenv("FLOWKIT_CACHE", str(tmp_path / "cache"))
    folder = tmp_path / "capture"
    folder.mkdir()
    for f in sorted((shared_data / "bandai-namco-1-sample" / "data").glob("*.bvh"))[:3]:
        shutil.copy(f, folder / f.name)
    first = load_dataset("bvh-folder", root=folder)
    (cached,) = (tmp_path / "cache").rglob("parsed-*.npz")
    if damage == "truncated":
        data = cached.read_bytes()
        cached.write_bytes(data[: len(data) // 2])
    else:
        np.savez(cached, positions=np.array([object()], dtype=object), lengths=np.zeros(1), meta=np.array("{}"))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        again = load_dataset("bvh-folder", root=folder)
    unreadable = [w for w in caught if "unreadable cache" in str(w.message)]
    assert len(unreadable) == 1 and str(cached) in str(unreadable[0].message)
    assert [p.shape for p in again.positions] == [p.shape for p in first.positions]
    assert load_cached_npz(cached, ("positions", "lengths", "meta")) is not None  # rewritten


@pytest.mark.parametrize("damage", ["truncated", "poisoned"])
def test_a_damaged_cached_evaluator_is_ignored_with_one_warning(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("FLOWKIT_CACHE", str(tmp_path))
    cached = cached_path("bandai-namco-2", "action")
    cached.parent.mkdir(parents=True)
    marker = tmp_path / "code-ran"
    if damage == "truncated":
        cached.write_bytes(SHIPPED_ACTION.read_bytes()[:1000])
    else:
        torch.save({"format": "x", "x": _Payload(marker)}, cached)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ev = load_evaluator("bandai-namco-2", train_if_missing=False)
    # the shipped evaluator, as when the cache is empty; the damaged file named once
    assert Path(ev.meta["file"]).resolve() == SHIPPED_ACTION.resolve() and not marker.exists()
    assert len(caught) == 1 and str(cached) in str(caught[0].message), [str(w.message) for w in caught]
