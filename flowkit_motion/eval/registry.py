"""``load_evaluator(name)``: the evaluator for a dataset, from the cache or trained once."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Optional, Union

from flowkit_motion.eval.evaluator import MotionEvaluator, load_humanact12_evaluator
from flowkit_motion.eval.train import RECIPE_VERSION, TRAINABLE, TrainEvaluatorConfig, data_version, train_evaluator

EVALUATOR_NAMES = ("bandai-namco-2", "bandai-namco-1", "humanact12")
# skeleton name -> evaluator name, for sample files that do not say which dataset they model
BY_SKELETON = {"bandai-namco-2": "bandai-namco-2", "smpl-24": "humanact12"}


def cached_path(data: str) -> Path:
    """Where the trained evaluator for ``data`` lives: cache_dir()/evaluators/<versioned name>.pt.

    The name carries the recipe version, the dataset's preprocessing version and a hash of
    its split file, so a change to any of them trains a new evaluator instead of reusing
    a stale one.
    """
    from flowkit_motion.data import cache_dir

    v = data_version(data)
    return (cache_dir() / "evaluators" /
            f"{data}-recipe{RECIPE_VERSION}-data{v['preprocess_version']}-split{v['split_sha256'][:12]}.pt")


def load_evaluator(
    name: str = "bandai-namco-2",
    path: Union[str, os.PathLike, None] = None,
    train_if_missing: bool = True,
    root: Any = None,
    log: Optional[Callable[[str], None]] = print,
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

    Returns:
        A :class:`MotionEvaluator`.

    Example:
        >>> ev = load_evaluator("bandai-namco-2")   # doctest: +SKIP
        >>> ev.features(x).shape                     # doctest: +SKIP
        torch.Size([1000, 30])
    """
    if name == "humanact12":
        return load_humanact12_evaluator(path)
    if name not in TRAINABLE:
        raise ValueError(f"evaluator: unknown name {name!r}; known: {', '.join(EVALUATOR_NAMES)}")
    if path is not None:
        return MotionEvaluator.load(path)
    target = cached_path(name)
    if target.is_file():
        return MotionEvaluator.load(target)
    if not train_if_missing:
        raise FileNotFoundError(f"no trained {name} evaluator at {target}; run `flowkit-motion train-evaluator --data {name}`")
    if log:
        log(f"[evaluator] no cached {name} evaluator; training one (cached at {target})")
    ev, report = train_evaluator(name, TrainEvaluatorConfig(), root=root, log=log)
    ev.save(target)
    if log:
        log(f"[evaluator] test-split accuracy {report['test_accuracy']:.3f} on {report['test_clips']} real clips, "
            f"{report['seconds']:.0f} s")
    return MotionEvaluator.load(target)
