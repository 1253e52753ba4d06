"""Pretrained models shipped inside the package: pack a trained run (read one with :mod:`flowkit_motion.method.packed`).

A pretrained folder ``flowkit_motion/pretrained/<name>/`` (or any folder) is a run folder
(the file names of :mod:`flowkit_motion.method.rundir`) reduced to what sampling and
evaluation need, plus provenance::

    config.toml             the run's resolved config
    meta.json               labels, styles, skeleton, shapes (as in the run)
    stage1/vqvae.pt         VQ-VAE weights as float16 (weights-only torch file)
    stage2/model.pt         stage-2 EMA weights as float16 + latent statistics (float32)
    evaluators/action.pt    the action evaluator the metrics were measured with
    evaluators/style.pt     the style evaluator (when the run was measured with one)
    LICENCE                 CC BY-NC 4.0 note for weights trained on Bandai-Namco data
    model_card.json         config, metrics, recommended sampling settings, sizes
    manifest.json           sha256 and size of every other file

float16 halves the size; integer buffers keep their type, and the latent statistics stay
float32 because every sample is scaled by them. Loading casts the weights back to float32
(``load_state_dict`` copies into the float32 parameters), so a pretrained folder loads
through the same code as a run. The packer measures what float16 costs (largest
difference of decoded positions against the float32 run, same seed) and writes it into
the model card. Weights-only torch files rather than safetensors: no new dependency, and
``torch.load(weights_only=True)`` already refuses code objects.

Example:
    >>> import flowkit_motion                                        # doctest: +SKIP
    >>> pipe = flowkit_motion.load_pretrained("dsdfm-bandai")         # doctest: +SKIP
    >>> pipe.sample(16, label="walk", style="elderly").positions.shape  # doctest: +SKIP
    (16, 60, 21, 3)
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Optional, Union

import torch

from flowkit.checksum import sha256_file
from flowkit.fileio import atomic_write_json, atomic_write_text
from flowkit.guidance import check_guidance_scale
from flowkit_motion.eval.evaluator import MotionEvaluator
from flowkit_motion.eval.registry import load_evaluator
from flowkit_motion.method import rundir
from flowkit_motion.method.packed import (
    EVALUATOR_DIR,
    EVALUATOR_FILES,
    FORMAT,
    FORMAT_VERSION,
    LICENCE_FILE,
    MANIFEST,
    MODEL_CARD,
    PRETRAINED_DIR,
)
from flowkit_motion.method.pipeline import load

MAX_BYTES = 10 * 1024 * 1024
SUBFOLDERS = (rundir.STAGE1_DIR, rundir.STAGE2_DIR, EVALUATOR_DIR)
LICENCE_TEXT = """\
Licence of these model weights: CC BY-NC 4.0 (Creative Commons Attribution-NonCommercial 4.0
International, https://creativecommons.org/licenses/by-nc/4.0/).

The weights were trained on the Bandai-Namco-Research-Motiondataset (Bandai Namco Research
Inc., https://github.com/BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset),
which is licensed CC BY-NC 4.0; models trained on it are shared under the same terms:
non-commercial use only, with attribution to Bandai Namco Research Inc.

The flowkit source code is licensed separately (see the project's licence).
"""


def _half(obj: Any) -> Any:
    """Floating tensors -> float16 (recursively through dicts); everything else unchanged."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu().half() if obj.is_floating_point() else obj.detach().cpu()
    if isinstance(obj, Mapping):
        return {k: _half(v) for k, v in obj.items()}
    return obj


def _metrics_summary(result: Mapping[str, Any]) -> dict[str, Any]:
    """Rows of an ``evaluate`` JSON as metric -> {mean, interval} (values dropped), and its
    plausibility rows (Real, Reconstruction, the model's; over all actions and per action)."""
    rows = {
        name: {m: {"mean": v["mean"], "interval": v["interval"]} for m, v in row.items()}
        for name, row in result["rows"].items()
    }
    keep = ("data", "mode", "n", "repeats", "seed", "notes", "plausibility")
    return {
        "rows": rows,
        **{k: result[k] for k in keep if k in result},
        "evaluator_checksum": result.get("evaluator", {}).get("checksum"),
        "style_evaluator_checksum": result.get("style_evaluator", {}).get("checksum"),
    }


def _fp16_difference(run: Path, packed: Path) -> float:
    """Largest |position| difference (m) between the float32 run and its float16 copy, 16 samples, seed 0."""
    a, b = load(run, device="cpu"), load(packed, device="cpu")
    x = a.sample(16, seed=0, sampler={"steps": 10} if "steps" in a.config["stage2"]["sampler"] else None)
    y = b.sample(16, seed=0, sampler={"steps": 10} if "steps" in b.config["stage2"]["sampler"] else None)
    return float(abs(x.positions - y.positions).max())


def _is_packed(folder: Path) -> bool:
    """True when ``folder`` holds a manifest of this format (a folder :func:`pack_pretrained` wrote)."""
    try:
        manifest = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(manifest, dict) and manifest.get("format") == FORMAT


def pack_pretrained(
    run: Union[str, os.PathLike],
    name: str,
    out_root: Union[str, os.PathLike, None] = None,
    *,
    evaluator: Union[str, os.PathLike, None] = None,
    style_evaluator: Union[str, os.PathLike, None] = None,
    metrics: Union[str, os.PathLike, None] = None,
    guidance: Optional[float] = None,
    snap: Optional[bool] = None,
    overwrite: bool = False,
    max_bytes: int = MAX_BYTES,
    log: Optional[Callable[[str], None]] = None,
) -> Path:
    """Write ``out_root/name/`` (default: the package's pretrained folder) from a trained run.

    Args:
        run: a complete run folder.
        name: folder name of the model (letters, digits, ``-``, ``_``, ``.``).
        out_root: where the folder goes (default :data:`PRETRAINED_DIR`).
        evaluator: action evaluator file (default: the cached one for the run's dataset).
        style_evaluator: style evaluator file (default: the cached one when the run is
            style-conditioned; required then).
        metrics: an ``evaluate`` JSON of this run, copied into the model card; its
            evaluator checksums must be the given evaluators'.
        guidance, snap: recommended sampling settings for the model card (defaults: the
            run's ``stage2.guidance``, 1.0 when unset, and its ``stage2.snap_to_codebook``).
        overwrite: replace an existing folder of that name.
        max_bytes: size limit of the folder (10 MB).
        log: gets one line naming the folder, its size and what float16 cost.

    Returns:
        The folder written.

    Raises:
        ValueError: incomplete run, bad name, existing folder, mismatching metrics, or a
            folder over ``max_bytes`` (nothing is written then).
    """
    run = Path(run)
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*", name):
        raise ValueError(f"name: {name!r} must be letters, digits, '.', '-' or '_' (a folder name)")
    out_root = Path(out_root) if out_root is not None else PRETRAINED_DIR
    target = out_root / name
    if target.exists() and not overwrite:
        raise ValueError(f"name: {target} exists; pass --overwrite or choose another --name")
    if target.exists() and not _is_packed(target):  # --overwrite replaces a packed model, nothing else
        raise ValueError(f"name: {target} is not a packed model (no {FORMAT} {MANIFEST}); refusing to replace it")
    meta = rundir.read_meta(run)
    pipe = load(run, device="cpu")
    data = pipe.config["data"]["name"]
    if guidance is not None:
        check_guidance_scale(guidance, "guidance")
        if not pipe.conditional:
            raise ValueError(f"guidance: run {run} is unconditional; a recommended guidance needs a conditional run")
    ev = MotionEvaluator.load(evaluator) if evaluator else load_evaluator(data, train_if_missing=False, log=None)
    styled = "style" in pipe.factors
    if style_evaluator:
        style_ev = MotionEvaluator.load(style_evaluator)
    elif styled:
        style_ev = load_evaluator(data, train_if_missing=False, log=None, target="style")
    else:
        style_ev = None
    summary = None
    if metrics is not None:
        result = json.loads(Path(metrics).read_text())
        summary = _metrics_summary(result)
        for what, e, key in (
            ("evaluator", ev, "evaluator_checksum"),
            ("style evaluator", style_ev, "style_evaluator_checksum"),
        ):
            if summary[key] and (e is None or e.checksum[:16] != summary[key]):
                raise ValueError(
                    f"metrics: {metrics} was measured with {what} {summary[key]}, not the given "
                    f"{e.checksum[:16] if e is not None else 'none'}"
                )

    out_root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", dir=out_root))
    try:
        for sub in SUBFOLDERS:
            (tmp / sub).mkdir()
        shutil.copyfile(run / rundir.CONFIG_FILE, tmp / rundir.CONFIG_FILE)
        packed_meta = {**meta, "checksums": {}}
        for rel in (rundir.STAGE1_FILE, rundir.STAGE2_FILE):
            state = torch.load(run / rel, map_location="cpu", weights_only=True)
            state["state_dict"] = _half(state["state_dict"])
            torch.save(state, tmp / rel)
            rundir.record_checksum(packed_meta, tmp, rel)  # the half-precision files are the ones loaded
        rundir.write_meta(tmp, packed_meta)
        ev.save(tmp / EVALUATOR_FILES["action"])
        if style_ev is not None:
            style_ev.save(tmp / EVALUATOR_FILES["style"])
        (tmp / LICENCE_FILE).write_text(LICENCE_TEXT)
        fp16 = _fp16_difference(run, tmp)
        s2 = pipe.config["stage2"]
        card = {
            "name": name,
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "licence": "CC BY-NC 4.0 (weights trained on data of Bandai Namco Research Inc.)",
            "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "source_run": run.name,
            "method": pipe.config["method"],
            "dataset": data,
            "cond": pipe.config["data"]["cond"],
            "label_names": pipe.label_names,
            "style_names": pipe.style_names,
            "parameters": pipe.num_parameters(),
            "weights_dtype": "float16",
            "fp16_max_abs_difference_m": fp16,
            "recommended_sampling": {
                "sampler": dict(s2["sampler"]),
                "guidance": float(s2.get("guidance", 1.0) if guidance is None else guidance),
                "snap": bool(s2["snap_to_codebook"] if snap is None else snap),
            },
            "metrics": summary,
            "evaluators": {"action": ev.describe(), "style": style_ev.describe() if style_ev is not None else None},
            "config": pipe.config,
            "train": {k: meta.get(k) for k in ("num_train_clips", "num_train_latents", "times", "device", "torch")},
        }
        for e in card["evaluators"].values():
            if e:
                e.pop("file", None)  # a path on the packing machine means nothing elsewhere
        atomic_write_json(tmp / MODEL_CARD, card)
        files = sorted(p for p in tmp.rglob("*") if p.is_file())
        entries = {p.relative_to(tmp).as_posix(): {"sha256": sha256_file(p), "bytes": p.stat().st_size} for p in files}
        total = sum(e["bytes"] for e in entries.values())
        if total > max_bytes:
            biggest = max(entries, key=lambda k: entries[k]["bytes"])
            raise ValueError(
                f"run: the packed model would take {total / 2**20:.2f} MiB, over the "
                f"{max_bytes / 2**20:.2f} MiB limit (largest file {biggest}, "
                f"{entries[biggest]['bytes'] / 2**20:.2f} MiB); nothing was written"
            )
        atomic_write_text(
            tmp / MANIFEST,
            json.dumps(
                {"format": FORMAT, "format_version": FORMAT_VERSION, "total_bytes": total, "files": entries}, indent=2
            )
            + "\n",
        )
        tmp.chmod(0o755)  # mkdtemp makes it private; installed package data must be readable
        for sub in SUBFOLDERS:
            (tmp / sub).chmod(0o755)
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if log is not None:
        log(
            f"packed {run} as {target} ({total / 2**20:.2f} MiB; float16 costs at most "
            f"{fp16 * 1000:.3f} mm per joint on 16 samples)"
        )
    return target


__all__ = ["MAX_BYTES", "pack_pretrained"]
