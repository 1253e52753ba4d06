"""``load_evaluator(name)``: the evaluator for a dataset, from the cache or trained once."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Optional, Union

from flowkit_motion.eval.evaluator import MotionEvaluator, load_humanact12_evaluator
from flowkit_motion.eval.train import (
    RECIPE_VERSION,
    TRAINABLE,
    TrainEvaluatorConfig,
    check_target,
    data_version,
    train_evaluator,
)

EVALUATOR_NAMES = ("bandai-namco-2", "bandai-namco-1", "humanact12")
# skeleton name -> evaluator name, for sample files that do not say which dataset they model
BY_SKELETON = {"bandai-namco-2": "bandai-namco-2", "smpl-24": "humanact12"}


def cached_path(data: str, target: str = "action") -> Path:
    """Where the trained evaluator for ``data`` lives: cache_dir()/evaluators/<versioned name>.pt.

    ``target="style"`` names the style evaluator (``<data>-style-...``).

    The name carries the recipe version, the dataset's preprocessing version and a hash of
    its split file, so a change to any of them trains a new evaluator instead of reusing
    a stale one.
    """
    from flowkit_motion.data import cache_dir

    v = data_version(data)
    stem = data if check_target(target) == "action" else f"{data}-style"
    return (cache_dir() / "evaluators" /
            f"{stem}-recipe{RECIPE_VERSION}-data{v['preprocess_version']}-split{v['split_sha256'][:12]}.pt")


def load_evaluator(
    name: str = "bandai-namco-2",
    path: Union[str, os.PathLike, None] = None,
    train_if_missing: bool = True,
    root: Any = None,
    log: Optional[Callable[[str], None]] = print,
    target: str = "action",
) -> MotionEvaluator:
    """The motion evaluator for a dataset.

    Args:
        name: "bandai-namco-2" or "bandai-namco-1" (trained on its train split, cached) or "humanact12"
            (the pretrained Action2Motion checkpoint from the shared data folder).
        path: explicit evaluator file (a trained one, or the HumanAct12 checkpoint).
        train_if_missing: train and cache the evaluator when no cached file exists
            (about 2 minutes on 2 cores); otherwise raise FileNotFoundError.
        root: dataset location for training.
        log: progress lines (None: quiet).
        target: "action", or "style" for the style evaluator (Bandai-Namco-2 only).

    Returns:
        A :class:`MotionEvaluator`.

    Example:
        >>> ev = load_evaluator("bandai-namco-2")   # doctest: +SKIP
        >>> ev.features(x).shape                     # doctest: +SKIP
        torch.Size([1000, 30])
    """
    check_target(target)
    if name == "humanact12":
        if target != "action":
            raise ValueError("target: the humanact12 evaluator recognises actions only")
        return load_humanact12_evaluator(path)
    if name not in TRAINABLE:
        raise ValueError(f"evaluator: unknown name {name!r}; known: {', '.join(EVALUATOR_NAMES)}")
    if path is not None:
        return MotionEvaluator.load(path)
    file = cached_path(name, target)
    if file.is_file():
        return MotionEvaluator.load(file)
    if not train_if_missing:
        raise FileNotFoundError(f"no trained {name} {target} evaluator at {file}; run `flowkit-motion "
                                f"train-evaluator --data {name} --target {target}`")
    if log:
        log(f"[evaluator] no cached {name} {target} evaluator; training one (cached at {file})")
    ev, report = train_evaluator(name, TrainEvaluatorConfig(), root=root, log=log, target=target)
    ev.save(file)
    if log:
        log(f"[evaluator] {target} test-split accuracy {report['test_accuracy']:.3f} on {report['test_clips']} real "
            f"clips, {report['seconds']:.0f} s")
    return MotionEvaluator.load(file)
