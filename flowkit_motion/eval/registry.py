"""``load_evaluator(name)``: the evaluator for a dataset, from the cache or trained once."""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from pathlib import Path
from typing import Any, Callable, Mapping, Optional, Union

from flowkit.cli_errors import CorruptFileError
from flowkit.fileio import atomic_write_json
from flowkit.outputs import check_output_file
from flowkit.registry import Registry
from flowkit_motion.data import bandai, cache_dir
from flowkit_motion.eval.evaluator import MotionEvaluator, load_humanact12_evaluator
from flowkit_motion.eval.shipped import shipped_evaluator
from flowkit_motion.eval.train import (
    RECIPE_VERSION,
    TRAINABLE,
    TrainEvaluatorConfig,
    check_target,
    data_version,
    train_evaluator,
)

# name -> loader(name, path, train_if_missing, root, log, target, data_options) -> MotionEvaluator
EVALUATORS = Registry(None, "evaluator")
# skeleton name -> evaluator name, for sample files that do not say which dataset they model
BY_SKELETON = {"bandai-namco-2": "bandai-namco-2", "smpl-24": "humanact12"}


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def _other_root(data: str, root: Any) -> Optional[str]:
    """The resolved ``root`` of a Bandai release when it is not the loader's default location, else None."""
    if root is None:
        return None

    resolved = Path(root).expanduser().resolve()
    return None if resolved == bandai.default_root(bandai.RELEASES[data]).expanduser().resolve() else str(resolved)


def cached_path(
    data: str, target: str = "action", root: Any = None, data_options: Optional[Mapping[str, Any]] = None
) -> Path:
    """Where the trained evaluator for ``data`` lives: cache_dir()/evaluators/<versioned name>.pt.

    The name carries the recipe version, the dataset's preprocessing version and a hash of
    its split, so a change to any of them trains a new evaluator instead of reusing a
    stale one, and the data root: a Bandai release read from anywhere but its default
    location gets ``-root<hash of the resolved folder>`` (the default location keeps the
    name it always had); a ``bvh-folder`` evaluator is keyed by the resolved folder, its
    label and parse options (:func:`flowkit_motion.eval.train.folder_key_options`) and its
    split with labels (:func:`flowkit_motion.eval.train.split_digest`, so the folder is read).

    Args:
        data: a trainable dataset ("bandai-namco-2", "bandai-namco-1", "bvh-folder").
        target: "action", or "style" for the style evaluator (``<data>-style-...``).
        root: the dataset's location (None: the loader's default; required for bvh-folder).
        data_options: loader options (bvh-folder: ``label_pattern``, ``scale``, ``up``, ``fps``, ...).

    Returns:
        the path (the file may not exist yet).

    Example:
        >>> cached_path("bandai-namco-2").name == cached_path("bandai-namco-2", root=None).name
        True
    """
    stem = data if check_target(target) == "action" else f"{data}-style"
    v = data_version(data, root, data_options)
    folder = cache_dir() / "evaluators"
    if data == "bvh-folder":
        key = json.dumps(
            {"root": str(Path(root).expanduser().resolve()), "options": v["options"], "split": v["split_sha256"]},
            sort_keys=True,
        )
        return folder / f"{stem}-recipe{RECIPE_VERSION}-parse{v['parse_version']}-{_digest(key)[:16]}.pt"
    name = f"{stem}-recipe{RECIPE_VERSION}-data{v['preprocess_version']}-split{v['split_sha256'][:12]}"
    other = _other_root(data, root)
    if other is not None:
        name += f"-root{_digest(other)[:12]}"
    return folder / f"{name}.pt"


def load_evaluator(
    name: str = "bandai-namco-2",
    path: Union[str, os.PathLike, None] = None,
    train_if_missing: bool = True,
    root: Any = None,
    log: Optional[Callable[[str], None]] = print,
    target: str = "action",
    data_options: Optional[Mapping[str, Any]] = None,
) -> MotionEvaluator:
    """The motion evaluator for a dataset.

    Args:
        name: "bandai-namco-2", "bandai-namco-1" or "bvh-folder" (trained on its train split,
            cached per :func:`cached_path`) or "humanact12" (the pretrained Action2Motion
            checkpoint from the shared data folder).
        path: explicit evaluator file (a trained one, or the HumanAct12 checkpoint).
        train_if_missing: train and cache the evaluator when neither a cached file nor a
            shipped one exists (about 2 minutes on 2 cores); otherwise raise
            FileNotFoundError. A Bandai release read from its default location uses the
            evaluator shipped with a pretrained model when no cached file exists and the
            shipped one was trained from the same data version
            (:func:`flowkit_motion.eval.shipped.shipped_evaluator`).
        root: dataset location for training.
        log: progress lines (None: quiet).
        target: "action", or "style" for the style evaluator (datasets with style labels).
        data_options: loader options (a bvh-folder's ``label_pattern``, ...).

    Returns:
        A :class:`MotionEvaluator`.

    Example:
        >>> ev = load_evaluator("bandai-namco-2")   # doctest: +SKIP
        >>> ev.features(x).shape                     # doctest: +SKIP
        torch.Size([1000, 30])
    """
    check_target(target)
    return EVALUATORS.get(name)(name, path, train_if_missing, root, log, target, data_options)


def _pretrained_humanact12(
    name: str, path: Any, train_if_missing: bool, root: Any, log: Any, target: str, data_options: Any
) -> MotionEvaluator:
    """The Action2Motion checkpoint of the shared data folder (or ``path``): actions only."""
    if target != "action":
        raise ValueError("target: the humanact12 evaluator recognises actions only")
    return load_humanact12_evaluator(path)


def _cached(file: Path) -> Optional[MotionEvaluator]:
    """The evaluator cached at ``file``, or None when there is none or it is damaged.

    A damaged cache file (truncated, edited, poisoned) is ignored with one warning naming
    it, like the dataset caches: the caller rebuilds it as if it were missing.
    """
    if not file.is_file():
        return None
    try:
        return MotionEvaluator.load(file)
    except CorruptFileError as exc:
        warnings.warn(f"unreadable cache ({exc}); ignored, as if missing", stacklevel=2)
        return None


def _trained_or_cached(
    name: str,
    path: Any,
    train_if_missing: bool,
    root: Any,
    log: Optional[Callable[[str], None]],
    target: str,
    data_options: Optional[Mapping[str, Any]],
) -> MotionEvaluator:
    """``path``, else the cached file, else the shipped one, else one trained now (:func:`load_evaluator`)."""
    if path is not None:
        return MotionEvaluator.load(path)
    file = cached_path(name, target, root=root, data_options=data_options)
    cached = _cached(file)
    if cached is not None:
        return cached
    if root is None and not data_options:
        found = shipped_evaluator(target, data_version(name))
        if found is not None:
            if log:
                log(
                    f"[evaluator] no cached {name} {target} evaluator; using the one shipped with the pretrained "
                    f"model ({found[0]})"
                )
            return found[1]
    if not train_if_missing:
        where = f" --data-root {root}" if root is not None else ""
        raise FileNotFoundError(
            f"no trained {name} {target} evaluator at {file}; run `flowkit-motion "
            f"train-evaluator --data {name}{where} --target {target}`"
        )
    if log:
        log(f"[evaluator] no cached {name} {target} evaluator; training one (cached at {file})")
    ev, report = train_evaluator(
        name, TrainEvaluatorConfig(), root=root, log=log, target=target, data_options=data_options
    )
    ev.save(file)
    if log:
        log(
            f"[evaluator] {target} test-split accuracy {report['test_accuracy']:.3f} on {report['test_clips']} real "
            f"clips, {report['seconds']:.0f} s"
        )
    return MotionEvaluator.load(file)


def train_and_save_evaluator(
    data: str = "bandai-namco-2",
    out: Optional[Any] = None,
    *,
    epochs: Optional[int] = None,
    seed: int = 0,
    target: str = "action",
    overwrite: bool = False,
    root: Any = None,
    report_path: Optional[Any] = None,
    log: Optional[Callable[[str], None]] = None,
    data_options: Optional[Mapping[str, Any]] = None,
) -> tuple[MotionEvaluator, Optional[dict[str, Any]], Path]:
    """Train the action (or style) evaluator of ``data`` and save it (``flowkit-motion train-evaluator``).

    Args:
        data: dataset name.
        out: evaluator file, refused when it exists unless ``overwrite``; None = the cache
            path :func:`flowkit_motion.eval.load_evaluator` looks in, where an existing
            evaluator is reused unless ``overwrite``.
        epochs: training epochs (None: the recipe's).
        seed: training seed.
        target: ``"action"`` or ``"style"``: what the recogniser learns (:func:`train_evaluator`).
        overwrite: replace an existing ``out`` or ``report_path``, and retrain over a cached
            evaluator.
        root: dataset location.
        report_path: also write the training report here as JSON (refused when it exists
            unless ``overwrite``).
        log: progress lines.
        data_options: loader options (a bvh-folder's ``label_pattern``, ...); part of the
            cache key of a bvh-folder evaluator.

    Returns:
        ``(evaluator, report, path)``; ``report`` is None when the cached evaluator was reused.

    Raises:
        flowkit.outputs.OutputExistsError: ``out`` or ``report_path`` exists (checked
            before any training).
    """
    if out:
        check_output_file(out, overwrite)
    path = Path(out) if out else cached_path(data, target, root=root, data_options=data_options)
    cached = None if overwrite or out else _cached(path)
    if cached is not None:
        return cached, None, path
    if report_path:
        check_output_file(report_path, overwrite, "--report")
    cfg = TrainEvaluatorConfig(seed=seed, **({"epochs": epochs} if epochs is not None else {}))
    ev, report = train_evaluator(data, cfg, root=root, log=log, target=target, data_options=data_options)
    ev.save(path)
    if report_path:
        atomic_write_json(report_path, report)
    return ev, report, path


for _name in TRAINABLE:
    EVALUATORS.register(_name, _trained_or_cached)
EVALUATORS.register("humanact12", _pretrained_humanact12)
