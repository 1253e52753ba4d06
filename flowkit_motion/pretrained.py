"""Pretrained models shipped inside the package: pack a trained run, load it by name.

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
from flowkit_motion.method.pipeline import load

PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"
FORMAT = "flowkit-motion-pretrained"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
MODEL_CARD = "model_card.json"
LICENCE_FILE = "LICENCE"
MAX_BYTES = 10 * 1024 * 1024
EVALUATOR_DIR = "evaluators"
EVALUATOR_FILES = {"action": Path(EVALUATOR_DIR) / "action.pt", "style": Path(EVALUATOR_DIR) / "style.pt"}
# a pretrained folder is a run folder (file names from flowkit_motion.method.rundir) plus the evaluators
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


def available_pretrained() -> list[str]:
    """Names of the pretrained models shipped in the package (folders with a manifest)."""
    if not PRETRAINED_DIR.is_dir():
        return []
    return sorted(p.name for p in PRETRAINED_DIR.iterdir() if (p / MANIFEST).is_file())


def resolve_pretrained(name_or_path: Union[str, os.PathLike]) -> Path:
    """The folder of a shipped name or an explicit folder path.

    Raises:
        ValueError: neither a shipped name nor a folder holding a manifest (lists the names).
    """
    text = str(name_or_path)
    path = Path(text)
    if path.is_dir() and (path / MANIFEST).is_file():
        return path
    shipped = PRETRAINED_DIR / text
    if os.sep not in text and (shipped / MANIFEST).is_file():
        return shipped
    names = available_pretrained()
    valid = ", ".join(names) if names else "none shipped in this installation"
    if path.is_dir():
        raise ValueError(f"pretrained: folder {path} has no {MANIFEST} (not a packed model); shipped models: {valid}")
    raise ValueError(f"pretrained: unknown model {text!r}; valid: {valid} (or a folder written by pack-pretrained)")


def verify_pretrained(folder: Union[str, os.PathLike]) -> dict[str, Any]:
    """Check every file of a pretrained folder against its manifest; return the manifest.

    Raises:
        ValueError: unreadable manifest, a missing file or a checksum mismatch (names the file).
    """
    folder = Path(folder)
    path = folder / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: unreadable manifest ({exc})") from None
    if manifest.get("format") != FORMAT or int(manifest.get("format_version", 0)) > FORMAT_VERSION:
        raise ValueError(f"{path}: not a {FORMAT} manifest of version <= {FORMAT_VERSION}")
    for rel, entry in manifest["files"].items():
        file = folder / rel
        if not file.is_file():
            raise ValueError(f"{file}: listed in {MANIFEST} but missing")
        digest = sha256_file(file)
        if digest != entry["sha256"]:
            raise ValueError(
                f"{file}: sha256 {digest[:16]}... does not match the manifest's {entry['sha256'][:16]}... "
                "(file corrupted or edited)"
            )
    return manifest


def load_pretrained(name_or_path: Union[str, os.PathLike], device: Optional[str] = None) -> Any:
    """A pretrained model as a :class:`flowkit_motion.method.pipeline.MotionPipeline`, checksums verified.

    Args:
        name_or_path: a shipped name (:func:`available_pretrained`) or a folder written by
            :func:`pack_pretrained`.
        device: "cpu", "cuda" or None (cuda when available).

    Returns:
        The pipeline; ``pipe.model_card`` holds the model card (recommended sampling
        settings under ``"recommended_sampling"``). The recommended guidance and snap
        setting are the pipeline's defaults, so ``pipe.sample(n)`` samples as the card's
        numbers were measured.

    Raises:
        ValueError: unknown name (valid ones listed) or a file whose checksum does not match.
    """
    folder = resolve_pretrained(name_or_path)
    verify_pretrained(folder)
    pipe = load(folder, device=device)
    pipe.model_card = json.loads((folder / MODEL_CARD).read_text())
    rec = pipe.model_card.get("recommended_sampling", {})
    if pipe.conditional and "guidance" in rec:
        pipe.config["stage2"]["guidance"] = float(rec["guidance"])
    if "snap" in rec:
        pipe.config["stage2"]["snap_to_codebook"] = bool(rec["snap"])
    return pipe


def recommended_sampling(
    pipe: Any,
    guidance: Optional[float] = None,
    snap: Optional[bool] = None,
) -> tuple[Optional[float], Optional[bool]]:
    """``(guidance, snap)``: the given values, or the model card's recommendation where None.

    A run without a model card, or an unconditional one (no guidance), keeps the values given.

    Example:
        >>> class Pipe: conditional, model_card = True, {"recommended_sampling": {"guidance": 2.0, "snap": False}}
        >>> recommended_sampling(Pipe()), recommended_sampling(Pipe(), 1.5, True)
        ((2.0, False), (1.5, True))
    """
    rec = (getattr(pipe, "model_card", None) or {}).get("recommended_sampling", {})
    if guidance is None and pipe.conditional:
        guidance = rec.get("guidance")
    if snap is None:
        snap = rec.get("snap")
    return guidance, snap


def pretrained_evaluators(name_or_path: Union[str, os.PathLike]) -> tuple[Any, Optional[Any]]:
    """(action evaluator, style evaluator or None) shipped with a pretrained model, checksums verified."""
    folder = resolve_pretrained(name_or_path)
    verify_pretrained(folder)
    style = folder / EVALUATOR_FILES["style"]
    return (
        MotionEvaluator.load(folder / EVALUATOR_FILES["action"]),
        MotionEvaluator.load(style) if style.is_file() else None,
    )


def shipped_evaluator(target: str, version: Mapping[str, Any]) -> Optional[tuple[Path, Any]]:
    """The evaluator a shipped pretrained model carries for this dataset version, if any.

    A fresh installation then measures with the very weights the published numbers were
    measured with, instead of training its own (minutes, and on another CPU not bit for
    bit the same weights).

    Args:
        target: "action" or "style".
        version: what the evaluator would be trained from now
            (:func:`flowkit_motion.eval.train.data_version`: dataset, preprocessing,
            split, recipe); only an evaluator whose model card records exactly this is used.

    Returns:
        (file, evaluator) with the pretrained folder's checksums verified, or None.
    """
    for name in available_pretrained():
        folder = PRETRAINED_DIR / name
        file = folder / EVALUATOR_FILES[target]
        try:
            card = json.loads((folder / MODEL_CARD).read_text())
        except (OSError, json.JSONDecodeError):
            continue  # not a usable pretrained folder; load_pretrained reports it when asked for
        described = (card.get("evaluators") or {}).get(target) or {}
        if file.is_file() and described.get("data") == dict(version):
            verify_pretrained(folder)
            return file, MotionEvaluator.load(file)
    return None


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


__all__ = [
    "MAX_BYTES",
    "PRETRAINED_DIR",
    "available_pretrained",
    "load_pretrained",
    "pack_pretrained",
    "pretrained_evaluators",
    "recommended_sampling",
    "resolve_pretrained",
    "shipped_evaluator",
    "verify_pretrained",
]
