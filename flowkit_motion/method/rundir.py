"""The run folder: the one module that writes it and reads it, so its file names live here only.

A run folder written by :func:`flowkit_motion.method.train.train_run`::

    RUN/flowkit-run.json   the marker: {"format": "flowkit_motion-run", "format_version": 1},
                           written first, so a folder is a run only when this project made it
    RUN/config.toml        the resolved method config (profile, overrides, "auto" values filled in)
    RUN/meta.json          written when the run starts ("complete": false), updated as each stage
                           finishes (stages.<name>, checksums.<file>: SHA-256 of its weights);
                           labels, skeleton, shapes, wall times, final losses, the settings each
                           stage's trainer ran with; "complete": true last, once both stages finished
    RUN/.lock              while a process writes the run (flowkit.train.lock.RunLock)
    RUN/stage1/vqvae.pt    the VQ-VAE
    RUN/stage1/...         stage-1 trainer checkpoints and metrics
    RUN/stage2/model.pt    EMA weights of the stage-2 network + latent normalisation
    RUN/stage2/...         stage-2 trainer checkpoints and metrics

flowkit's Trainer writes its own ``config.toml`` (a ``TrainConfig``, another schema) into each
stage folder; :func:`fold_trainer_config` moves it into ``meta.json`` once the stage is done,
so a finished run holds one config. Folders written before that (three ``config.toml`` files,
``stage1.profile`` instead of ``stage1.preset``) still load: only ``RUN/config.toml`` is read.
Loading verifies each weight file against its recorded digest; runs written before digests
were recorded load with a note.

A folder is a run when it holds the marker, or (runs written before the marker existed)
when it has exactly an earlier version's layout: a ``config.toml`` and a ``meta.json`` of
this project's format (an object with a boolean ``complete``; a complete one names its
labels and both stages). ``--overwrite`` deletes only the entries a run consists of
(:data:`RUN_ENTRIES`) and refuses a run folder holding anything else.

Example:
    >>> import tempfile, pathlib
    >>> run = pathlib.Path(tempfile.mkdtemp())
    >>> _ = write_meta(run, {"complete": True, "label_names": ["walk"]})
    >>> read_meta(run)["label_names"]
    ['walk']
"""

from __future__ import annotations

import io
import json
import os
import shutil
import sys
from pathlib import Path
from typing import Any, Mapping, Optional, Union

import torch

from flowkit.checksum import ChecksumError, load_failure, sha256_file, verify_file
from flowkit.cli_errors import CorruptFileError
from flowkit.fileio import atomic_path, atomic_write_bytes, atomic_write_json
from flowkit.outputs import clear_owned, foreign_entries
from flowkit.train.lock import LOCK_NAME
from flowkit_motion.method.config import read_toml, save_config, upgrade_config
from flowkit_motion.vqvae.train import CHECKPOINT_FILE, load_vqvae

PathLike = Union[str, "os.PathLike[str]"]

MARKER_FILE = "flowkit-run.json"
RUN_FORMAT = "flowkit_motion-run"
RUN_FORMAT_VERSION = 1
CONFIG_FILE = "config.toml"
META_FILE = "meta.json"
STAGE1_DIR = "stage1"
STAGE2_DIR = "stage2"
STAGE1_FILE = Path(STAGE1_DIR) / CHECKPOINT_FILE
STAGE2_FILE = Path(STAGE2_DIR) / "model.pt"
# EMA snapshots taken during stage 2 (flowkit.train.hooks.EMASnapshots), when asked for
SNAPSHOTS_DIR = Path(STAGE2_DIR) / "snapshots"
# what flowkit's Trainer writes into the folder it trains in
TRAINER_CONFIG_FILE = "config.toml"
# the top-level entries of a run folder: what train --overwrite may delete (the run's files,
# the writer's lock, and what evaluate and plot write into a run by default)
RUN_ENTRIES = (MARKER_FILE, CONFIG_FILE, META_FILE, ".lock", STAGE1_DIR, STAGE2_DIR, "eval", "curves.png")


def owns_entry(path: Path) -> bool:
    """True for a top-level entry a run folder consists of (or a temporary file of one that
    a killed atomic write left: ``.meta.json.<random>.tmp.json``)."""
    name = path.name
    return name in RUN_ENTRIES or any(name.startswith(f".{e}.") and ".tmp" in name for e in RUN_ENTRIES)


def write_marker(run_dir: PathLike) -> Path:
    """Mark ``run_dir`` as a run folder of this project (atomically)."""
    return atomic_write_json(Path(run_dir) / MARKER_FILE, {"format": RUN_FORMAT, "format_version": RUN_FORMAT_VERSION})


def read_marker(run_dir: PathLike) -> Optional[dict[str, Any]]:
    """The marker of ``run_dir``, or None when it has none.

    Raises:
        ValueError: a marker of another format, unreadable, or of a newer format version.
    """
    path = Path(run_dir) / MARKER_FILE
    if not path.is_file():
        return None
    try:
        marker = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path} is not a {RUN_FORMAT} marker (not JSON: {exc})".splitlines()[0]) from None
    if not isinstance(marker, dict) or marker.get("format") != RUN_FORMAT:
        raise ValueError(f"{path} is not a {RUN_FORMAT} marker")
    version = marker.get("format_version")
    if not isinstance(version, int) or version > RUN_FORMAT_VERSION:
        raise ValueError(
            f"{path}: run format version {version!r} is newer than this flowkit_motion reads ({RUN_FORMAT_VERSION})"
        )
    return marker


def _earlier_layout(folder: Path) -> bool:
    """A run written before the marker existed: config.toml + meta.json of this project's format."""
    if not (folder / CONFIG_FILE).is_file():
        return False
    try:
        meta = read_meta_or_none(folder)
    except ValueError:
        return False
    if meta is None or not isinstance(meta.get("complete"), bool):
        return False
    if not isinstance(meta.get("stages", {}), dict):
        return False
    if meta["complete"]:
        return isinstance(meta.get("label_names"), list) and "stage1" in meta and "stage2" in meta
    return set(meta) <= {"complete", "stages", "checksums", "launch", "batch_size_lowered"}


def is_run(folder: PathLike) -> bool:
    """True when ``folder`` is a run folder: it holds the marker, or an earlier version's layout.

    Raises:
        ValueError: the marker is of another format or a newer version.

    Example:
        >>> import tempfile, pathlib
        >>> project = pathlib.Path(tempfile.mkdtemp())
        >>> _ = (project / "config.toml").write_text("[tool]")
        >>> is_run(project)
        False
    """
    folder = Path(folder)
    if (folder / MARKER_FILE).exists():
        return read_marker(folder) is not None
    return _earlier_layout(folder)


def folder_state(out: PathLike, overwrite: bool, resume: bool, resume_command: str, overwrite_command: str) -> str:
    """What ``out`` holds: "absent" (missing or empty), "complete" or "incomplete".

    Args:
        out: the run folder.
        overwrite / resume: what the caller was asked to do with an existing run.
        resume_command / overwrite_command: the commands quoted when the flags do not
            allow going on.

    Raises:
        ValueError: ``out`` is a file or a foreign folder, or holds a run that neither flag
            allows touching (the message quotes the commands that do).

    Example:
        >>> import tempfile, pathlib
        >>> folder_state(pathlib.Path(tempfile.mkdtemp()) / "new", False, False, "R", "O")
        'absent'
    """
    out = Path(out)
    if not out.exists():
        return "absent"
    if not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a folder")
    rest = [p.name for p in out.iterdir() if p.name != LOCK_NAME]
    if not rest or (rest == [MARKER_FILE] and read_marker(out) is not None):
        return "absent"  # empty, or a run killed before it wrote anything but its marker
    if not is_run(out):
        raise ValueError(
            f"refusing to write into {out}: it is not empty and not a flowkit_motion run folder (no {MARKER_FILE}, "
            "and not the layout of a run written by an earlier version); choose another --out"
        )
    if overwrite:
        foreign = foreign_entries(out, owns_entry)
        if foreign:
            raise ValueError(
                f"refusing to overwrite run folder {out}: it also holds {', '.join(foreign[:5])}"
                f"{f' and {len(foreign) - 5} more' if len(foreign) > 5 else ''}, which a run does not consist of; "
                "move them or choose another --out"
            )
    try:
        meta = read_meta_or_none(out)
    except ValueError:
        meta = None  # unreadable: an unfinished run (a resume rewrites it)
    if meta is not None and meta.get("complete") is True:
        if not (overwrite or resume):
            raise ValueError(
                f"run folder {out} holds a complete run; replace it with: {overwrite_command} (or choose another --out)"
            )
        return "complete"
    if not (overwrite or resume):
        raise ValueError(
            f"run folder {out} holds an unfinished run (finished stages: {finished_stages(meta)}); "
            f"continue it with: {resume_command} or start it over with: {overwrite_command}"
        )
    return "incomplete"


def clear(out: PathLike) -> None:
    """Delete the entries of the run folder ``out`` (:data:`RUN_ENTRIES`), keeping the lock of
    the process writing it.

    Raises:
        OutputExistsError: ``out`` holds an entry a run does not consist of (nothing deleted).
    """
    clear_owned(out, owns_entry, keep=lambda p: p.name == LOCK_NAME)


def write_config(run_dir: PathLike, cfg: Mapping[str, Any]) -> Path:
    """Write the resolved config of the run (atomically)."""
    return save_config(cfg, Path(run_dir) / CONFIG_FILE)


def read_run_config(run_dir: PathLike) -> dict[str, Any]:
    """The resolved config saved in a run folder (old key names upgraded).

    Raises:
        FileNotFoundError: the folder or its config.toml is missing (message names it).
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run folder {run_dir} does not exist")
    path = run_dir / CONFIG_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir} is not a flowkit_motion run: {CONFIG_FILE} is missing")
    return upgrade_config(read_toml(path), warn=False)


def write_meta(run_dir: PathLike, meta: Mapping[str, Any]) -> Path:
    """Write ``meta.json`` (atomically); ``"complete": true`` marks a finished run."""
    return atomic_write_json(Path(run_dir) / META_FILE, dict(meta))


def read_meta_or_none(run_dir: PathLike) -> Optional[dict[str, Any]]:
    """The run's ``meta.json`` as a dict, or None when there is none (yet).

    Raises:
        ValueError: the file is not JSON or not a JSON object (message names the file and line).
    """
    path = Path(run_dir) / META_FILE
    if not path.is_file():
        return None
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path} is not a text file ({exc.reason})") from exc
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from exc
    if not isinstance(meta, dict):
        raise ValueError(f"{path} must hold a JSON object, got {type(meta).__name__}")
    return meta


def finished_stages(meta: Optional[Mapping[str, Any]]) -> str:
    """The stages ``meta`` records as finished, as text ("stage1", "none", ...)."""
    return ", ".join((meta or {}).get("stages") or {}) or "none"


def read_meta(run_dir: PathLike, complete: bool = True) -> dict[str, Any]:
    """The run's ``meta.json``.

    Args:
        run_dir: the run folder.
        complete: refuse a run whose training did not finish.

    Raises:
        FileNotFoundError: no meta.json.
        ValueError: unreadable meta.json (file and line named); an incomplete run (with ``complete``).
    """
    meta = read_meta_or_none(run_dir)
    if meta is None:
        raise FileNotFoundError(f"{run_dir} is not a complete flowkit_motion run: {META_FILE} is missing")
    if complete and meta.get("complete") is not True:
        raise ValueError(
            f"run {run_dir} is incomplete (finished stages: {finished_stages(meta)}); continue its "
            "training with flowkit-motion train ... --resume"
        )
    return meta


def record_checksum(meta: dict[str, Any], run_dir: PathLike, rel: PathLike) -> str:
    """Store the SHA-256 of ``run_dir/rel`` in ``meta["checksums"]``; returns it."""
    digest = sha256_file(Path(run_dir) / rel)
    meta.setdefault("checksums", {})[Path(rel).as_posix()] = digest
    return digest


_NOTED: set[str] = set()


def verify_checksum(run_dir: PathLike, meta: Optional[Mapping[str, Any]], rel: PathLike, what: str) -> Path:
    """Check ``run_dir/rel`` against the digest recorded in ``meta`` (a note once per run when none is).

    Raises:
        ChecksumError: the file differs from the recorded digest (message names it).
        FileNotFoundError: the file is missing.
    """
    path = Path(run_dir) / rel
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path} is missing")
    digest = ((meta or {}).get("checksums") or {}).get(Path(rel).as_posix())
    if digest is None:
        key = str(Path(run_dir).resolve())
        if key not in _NOTED:
            _NOTED.add(key)
            print(
                f"flowkit_motion: note: run {run_dir} records no checksums (written by an older version); "
                "its weight files are loaded unverified",
                file=sys.stderr,
            )
        return path
    return verify_file(path, digest, what)


def verify_complete(run_dir: PathLike, overwrite_command: str) -> bool:
    """Check both weight files of the complete run ``run_dir`` against their digests.

    Returns:
        True when digests were recorded and match; False for a run written before digests
        were (a note is printed).

    Raises:
        ChecksumError: a weight file was altered (the message names it and says how to retrain).
        FileNotFoundError: a weight file is missing.
    """
    meta = read_meta(run_dir)
    try:
        for rel, what in ((STAGE1_FILE, "stage-1 checkpoint"), (STAGE2_FILE, "stage-2 checkpoint")):
            verify_checksum(run_dir, meta, rel, what)
    except ChecksumError as exc:
        raise ChecksumError(f"{exc}; a complete run cannot be resumed: retrain it with: {overwrite_command}") from None
    return bool(meta.get("checksums"))


def finished_stage1(run_dir: PathLike) -> Path:
    """The VQ-VAE file of ``run_dir`` after checking that its stage 1 finished (and its digest).

    Raises:
        FileNotFoundError: no VQ-VAE file.
        ValueError: stage 1 of that run did not finish.
        ChecksumError: the file differs from its recorded digest.
    """
    run_dir = Path(run_dir)
    meta = read_meta_or_none(run_dir)
    if not (run_dir / STAGE1_FILE).is_file():
        raise FileNotFoundError(f"--stage1-from {run_dir}: {STAGE1_FILE} is missing")
    done = meta is not None and (meta.get("complete") is True or "stage1" in (meta.get("stages") or {}))
    if not done:
        raise ValueError(
            f"--stage1-from {run_dir}: its stage 1 did not finish (no finished stage 1 in "
            f"{META_FILE}); resume that run first"
        )
    return verify_checksum(run_dir, meta, STAGE1_FILE, "stage-1 checkpoint")


def fold_trainer_config(stage_dir: PathLike) -> dict[str, Any]:
    """Remove the trainer's ``config.toml`` from a finished stage folder and return its settings.

    The caller records them in ``meta.json``; an absent file gives ``{}``.
    """
    path = Path(stage_dir) / TRAINER_CONFIG_FILE
    if not path.is_file():
        return {}
    settings = read_toml(path)
    path.unlink()
    return settings


def load_stage1(run_dir: PathLike, device: Any = None) -> Any:
    """The run's stage-1 VQ-VAE, in eval mode.

    Raises:
        FileNotFoundError: the checkpoint is missing (message names it).
    """
    path = Path(run_dir) / STAGE1_FILE
    if not path.is_file():
        raise FileNotFoundError(f"stage-1 checkpoint {path} is missing (was stage 1 trained?)")
    return load_vqvae(path, device=device or "cpu").eval()


def copy_stage1(source_run: PathLike, run_dir: PathLike) -> Path:
    """Copy another run's VQ-VAE into ``run_dir`` (runs sharing one latent space).

    Raises:
        FileNotFoundError: ``source_run`` has no VQ-VAE.
    """
    source = Path(source_run) / STAGE1_FILE
    if not source.is_file():
        raise FileNotFoundError(f"--stage1-from {source_run}: {STAGE1_FILE} is missing")
    target = Path(run_dir) / STAGE1_FILE
    target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(target) as tmp:
        shutil.copy2(source, tmp)
    verify_checksum(run_dir, read_meta_or_none(source_run), STAGE1_FILE, "stage-1 checkpoint")
    return target


def save_stage2(run_dir: PathLike, model: Any, latent_shape: Any, num_classes: Any, stats: Mapping[str, Any]) -> Path:
    """Write the stage-2 network (CPU weights), its latent shape, class count(s) and latent statistics."""

    path = Path(run_dir) / STAGE2_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()  # serialise first: a full disk then fails in a plain write naming the file
    torch.save(
        {
            "state_dict": model.state_dict(),
            "latent_shape": list(latent_shape),
            "num_classes": num_classes,
            "stats": dict(stats),
        },
        buf,
    )
    return atomic_write_bytes(path, buf.getvalue())


def load_stage2(run_dir: PathLike) -> dict[str, Any]:
    """The stage-2 checkpoint: ``state_dict``, ``latent_shape``, ``num_classes``, ``stats``.

    Raises:
        FileNotFoundError: the checkpoint is missing (message names it).
        flowkit.cli_errors.CorruptFileError: the file is not a readable stage-2 checkpoint (exit 1).
    """
    path = Path(run_dir) / STAGE2_FILE
    if not path.is_file():
        raise FileNotFoundError(f"stage-2 checkpoint {path} is missing (was stage 2 trained?)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        tuple(state["latent_shape"])
    except Exception as exc:  # a truncated or foreign file of a run without checksums
        raise CorruptFileError(f"stage-2 checkpoint {path} is not readable ({load_failure(exc)})") from exc
    return state


__all__ = [
    "CONFIG_FILE",
    "MARKER_FILE",
    "META_FILE",
    "RUN_ENTRIES",
    "RUN_FORMAT",
    "RUN_FORMAT_VERSION",
    "STAGE1_DIR",
    "STAGE1_FILE",
    "SNAPSHOTS_DIR",
    "STAGE2_DIR",
    "STAGE2_FILE",
    "TRAINER_CONFIG_FILE",
    "clear",
    "copy_stage1",
    "finished_stage1",
    "finished_stages",
    "fold_trainer_config",
    "folder_state",
    "is_run",
    "load_stage1",
    "load_stage2",
    "owns_entry",
    "read_marker",
    "read_meta",
    "read_meta_or_none",
    "read_run_config",
    "record_checksum",
    "save_stage2",
    "verify_checksum",
    "verify_complete",
    "write_config",
    "write_marker",
    "write_meta",
]
