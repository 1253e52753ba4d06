"""The whole motion pipeline on a dataset other than Bandai-2, through the real CLI.

On the dataset-1 sample (22 real clips, 18 in the train split), with the tiny profile:
``train`` (as ``bandai-namco-1`` and as a plain ``bvh-folder``), ``train-evaluator``,
``sample``, ``evaluate``, ``render``, ``export-bvh`` and ``view``, each in its own process.
The exported BVH files must have the hierarchy of the source: the BVH files themselves for
the folder run, the registered Bandai skeleton (dataset-1 is read onto its 21 joints) for
the ``bandai-namco-1`` run. The folder gets its own evaluator (``train-evaluator --data
bvh-folder``), which ``evaluate --run`` of the folder run finds in the cache by the run's
root and label options; the 21-joint evaluator is refused for it before any sampling.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from flowkit_motion.data import get_skeleton, load_samples, read_bvh

SAMPLE = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "bandai-namco-1-sample"
PATTERN = r"dataset-1_(?P<label>[^_]+)_"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not (SAMPLE / "data").is_dir(), reason="the dataset-1 sample is not in ../shared/data"),
]


def cli(*args: str, cwd: Path, expect: int = 0) -> str:
    """Run ``flowkit-motion ARGS`` in a fresh process; its output, or the failure with it
    when the exit code is not ``expect``."""
    env = {**os.environ, "FLOWKIT_CACHE": str(cwd / "cache"), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "flowkit_motion", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == expect, f"flowkit-motion {' '.join(args)} exited {proc.returncode}:\n{out}"
    return out


def train(cwd: Path, out: str, *data_args: str) -> dict:
    log = cli("train", "--config", "dsdfm", "--profile", "tiny", *data_args, "--out", out, "--no-progress", cwd=cwd)
    # 18 clips x 2 windows = 36 latents: the tiny profile's stage-2 batch of 64 is lowered, and said so
    assert "stage 2: batch_size 64 is larger than the 36 training items; using batch_size 36" in log
    meta = json.loads((cwd / out / "meta.json").read_text())
    assert meta["complete"] and meta["num_train_clips"] == 18 and meta["num_train_latents"] == 36
    assert meta["batch_size_lowered"] == {"stage2": {"configured": 64, "used": 36}}
    assert "batch_size = 36" in (cwd / out / "config.toml").read_text()
    for item in meta["skipped_files"]:  # every skipped file is in the training log too, with its reason
        assert f"data: skipped {item['file']}: {item['reason']}" in log
    return meta


def hierarchy(motion) -> tuple[list[str], list[int], np.ndarray]:
    return list(motion.joint_names), [int(p) for p in motion.parents], np.asarray(motion.offsets, dtype=np.float64)


def test_bandai1_and_bvh_folder_end_to_end(tmp_path):
    # -- as the Bandai dataset-1 release: train, own evaluator, sample, evaluate, render, export, view
    meta = train(tmp_path, "b1", "--data", "bandai-namco-1", "--data-root", str(SAMPLE))
    assert meta["dataset"] == "bandai-namco-1" and meta["skeleton"] == "bandai-namco-2" and meta["skipped_files"] == []
    cli(
        "train-evaluator",
        "--data",
        "bandai-namco-1",
        "--data-root",
        str(SAMPLE),
        "--epochs",
        "2",
        "--out",
        "ev.pt",
        cwd=tmp_path,
    )
    # one action seen in both splits: multimodality needs >= 20 motions per class present and
    # diversity 200 pairs, so 200 motions of "walk"
    cli("sample", "--run", "b1", "--n", "200", "--label", "walk", "--out", "b1/s.npz", "--no-progress", cwd=tmp_path)
    log = cli(
        "evaluate",
        "--samples",
        "b1/s.npz",
        "--data",
        "bandai-namco-1",
        "--data-root",
        str(SAMPLE),
        "--evaluator",
        "ev.pt",
        "--n",
        "200",
        "--repeats",
        "2",
        cwd=tmp_path,
    )
    assert "conditional evaluation on bandai-namco-1" in log
    result = json.loads((tmp_path / "b1" / "s.eval.json").read_text())
    assert result["evaluator"]["name"] == "bandai-namco-1" and set(result["rows"]) == {"Real", "Generated"}
    assert all(np.isfinite(result["rows"][row]["fid"]["mean"]) for row in ("Real", "Generated"))
    cli("render", "b1/s.npz", "--out", "b1/grid.png", "--max", "2", "--frames", "2", cwd=tmp_path)
    assert (tmp_path / "b1" / "grid.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    cli("export-bvh", "b1/s.npz", "--out", "b1/bvh", cwd=tmp_path)
    files = sorted((tmp_path / "b1" / "bvh").glob("*.bvh"))
    assert len(files) == 200
    skel = get_skeleton("bandai-namco-2")
    names, parents, offsets = hierarchy(read_bvh(files[0]))
    assert names == list(skel.joint_names) and parents == list(skel.parents)
    np.testing.assert_allclose(offsets, np.asarray(skel.rest_offsets), atol=1e-8)
    cli("view", "b1/s.npz", "--out", "b1/view.html", "--n", "2", cwd=tmp_path)
    assert "<html" in (tmp_path / "b1" / "view.html").read_text()[:500].lower()

    # -- the same BVH files as a plain folder: their own 22-joint hierarchy travels with the run
    folder = tmp_path / "mine"
    folder.mkdir()
    for f in sorted((SAMPLE / "data").glob("*.bvh")):
        shutil.copy(f, folder / f.name)
    (folder / "notes.bvh").write_text("not a BVH file\n")  # a bad file, skipped with its reason
    meta = train(
        tmp_path,
        "mine-run",
        "--data",
        "bvh-folder",
        "--data-root",
        "mine",
        "--label-pattern",
        PATTERN,
        "--set",
        'data.on_error="skip"',
    )
    assert [s["file"] for s in meta["skipped_files"]] == ["notes.bvh"] and meta["skipped_files"][0]["reason"]
    src_names, src_parents, src_offsets = hierarchy(read_bvh(folder / "dataset-1_bow_normal_001.bvh"))
    assert meta["skeleton"]["joint_names"] == src_names and len(src_names) == 22
    cli("sample", "--run", "mine-run", "--n", "3", "--out", "mine-run/s.npz", "--no-progress", cwd=tmp_path)
    samples = load_samples(tmp_path / "mine-run" / "s.npz")
    assert samples.skeleton.num_joints == 22 and list(samples.skeleton.joint_names) == src_names
    cli("export-bvh", "mine-run/s.npz", "--out", "mine-run/bvh", cwd=tmp_path)
    exported = sorted((tmp_path / "mine-run" / "bvh").glob("*.bvh"))
    assert len(exported) == 3
    for f in exported:
        names, parents, offsets = hierarchy(read_bvh(f))
        assert names == src_names and parents == src_parents
        np.testing.assert_allclose(offsets, src_offsets, atol=1e-8)  # metres, written in cm with 6 decimals
    cli("render", "mine-run/s.npz", "--out", "mine-run/grid.png", "--max", "2", "--frames", "2", cwd=tmp_path)
    cli("view", "mine-run/s.npz", "--out", "mine-run/view.html", cwd=tmp_path)
    assert (tmp_path / "mine-run" / "view.html").stat().st_size > 0

    # -- the folder's own evaluator (22 joints, the pattern's labels), cached by root + label options
    log = cli(
        "train-evaluator",
        "--data",
        "bvh-folder",
        "--data-root",
        "mine",
        "--label-pattern",
        PATTERN,
        "--on-error",
        "skip",
        "--epochs",
        "2",
        cwd=tmp_path,
    )
    saved = Path(next(line.split()[1] for line in log.splitlines() if line.startswith("saved ")))
    assert saved.parent == tmp_path / "cache" / "evaluators" and saved.name.startswith("bvh-folder-recipe1-")
    folder_ev = torch.load(saved, weights_only=True)
    assert folder_ev["skeleton_description"]["joint_names"] == src_names
    # the 21-joint evaluator of the bandai-namco-1 run does not fit: one line naming both, before sampling
    err = cli(
        "evaluate",
        "--run",
        "mine-run",
        "--evaluator",
        "ev.pt",
        "--label",
        "walk",
        "--n",
        "200",
        "--repeats",
        "2",
        cwd=tmp_path,
        expect=2,
    )
    assert err.strip() == (
        f"flowkit-motion evaluate: error: run mine-run: skeleton {meta['skeleton']['name']!r} "
        "but the bandai-namco-1 evaluator needs 'bandai-namco-2' (22 joints, the evaluator's 21)"
    )
    # no --data, --data-root or --evaluator: the run's own data section leads to the folder's evaluator
    log = cli("evaluate", "--run", "mine-run", "--label", "walk", "--n", "200", "--repeats", "2", cwd=tmp_path)
    assert "conditional evaluation on bvh-folder" in log and "training one" not in log
    result = json.loads((tmp_path / "mine-run" / "eval" / "metrics.json").read_text())
    assert result["data"] == "bvh-folder" and result["evaluator"]["name"] == "bvh-folder"
    assert result["evaluator"]["file"] == str(saved) and set(result["rows"]) == {"Real", "Reconstruction", "mine-run"}
    assert all(np.isfinite(result["rows"][row]["fid"]["mean"]) for row in result["rows"])
