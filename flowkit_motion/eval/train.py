"""Train the Action2Motion-architecture recogniser on a dataset's train split.

Recipe (``RECIPE_VERSION``; bump it when anything below changes, so cached evaluators
trained with an older recipe are not reused):
- one random 60-frame window per train clip per epoch (``MotionClips.windows(mode="random")``:
  the augmentation), preprocessed as the evaluator will preprocess any motion;
- inputs standardised per channel with train-set statistics during training; the affine
  map is then folded into the GRU's input weights (W' = W / s, b' = b - W' m), so the saved
  network is exactly the Action2Motion architecture on raw positions;
- Adam (lr 3e-3, batch 128, 16 epochs) with a one-cycle learning-rate schedule, gradient
  clipping at norm 1, one torch thread;
- test-split accuracy on the centred ("eval") window of every REAL held-out clip.

``target="style"`` trains the same recipe on the clips' style labels (Bandai-Namco-2's 7
styles) instead of their actions: the style evaluator.

``bvh-folder`` (any folder of BVH files with labels) trains on the folder's own skeleton
and its deterministic split; its preprocessing turns clips to face +Z only when the
skeleton's facing joints were found (``Skeleton.facing``), else it subtracts the root only.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Optional

import numpy as np
import torch
from torch.nn import functional as F

from flowkit.checks import check_positive, check_positive_int
from flowkit.progress import Progress
from flowkit_motion.data import bandai, folder, load_dataset
from flowkit_motion.data.folder import load_bvh_folder
from flowkit_motion.eval.evaluator import MotionEvaluator
from flowkit_motion.eval.model import ActionRecognizer

RECIPE_VERSION = 1
WINDOW = 60
# datasets on the Bandai skeleton (dataset-1 is read onto dataset-2's 21 joints), each with a committed split;
# bvh-folder: the preprocessing depends on the folder's skeleton (None here, see preprocess_for)
TRAINABLE = {"bandai-namco-2": "facing-z,root-xyz", "bandai-namco-1": "facing-z,root-xyz", "bvh-folder": None}
# bvh-folder loader options that change the clips or their labels (on_error / strict only decide which files
# are read, which the split digest records)
FOLDER_KEY_OPTIONS = ("label_pattern", "scale", "up", "fps")
TARGETS = ("action", "style")


def check_target(target: str) -> str:
    """``"action"`` or ``"style"`` (ValueError naming ``target`` otherwise)."""
    if target not in TARGETS:
        raise ValueError(f"target must be one of {', '.join(TARGETS)}, got {target!r}")
    return target


def clip_targets(clips: Any, target: str, actions: np.ndarray) -> np.ndarray:
    """Per-window class labels of ``clips.windows(...)`` (one window per clip, in clip order)."""
    return actions if target == "action" else np.asarray(clips.styles, dtype=np.int64)


@dataclass
class TrainEvaluatorConfig:
    """Options of :func:`train_evaluator` (defaults: the cached evaluator's recipe)."""

    epochs: int = 16
    batch_size: int = 128
    lr: float = 3e-3
    seed: int = 0
    # one thread: a GRU's per-step matmuls are too small to split, and on a busy machine
    # the GRU's products are too small to split: a second OpenMP thread only spin-waits
    threads: int = 1

    def __post_init__(self) -> None:
        check_positive_int(self.epochs, "epochs")
        check_positive_int(self.batch_size, "batch_size")
        check_positive(self.lr, "lr")
        check_positive_int(self.threads, "threads")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"seed must be an int, got {self.seed!r}")


def preprocess_for(data: str, skeleton: Any) -> str:
    """The evaluator preprocessing of dataset ``data`` on ``skeleton`` (:data:`PREPROCESSINGS`).

    Example:
        >>> from flowkit_motion.data import skeleton_from_hierarchy
        >>> preprocess_for("bvh-folder", skeleton_from_hierarchy(["Hips", "Spine"], [-1, 0]))
        'root-xyz'
    """
    if TRAINABLE.get(data):
        return TRAINABLE[data]
    return "facing-z,root-xyz" if tuple(skeleton.facing) != (0, 0, 0, 0) else "root-xyz"


def folder_key_options(data_options: Optional[Mapping[str, Any]] = None) -> dict[str, Any]:
    """The bvh-folder loader options an evaluator depends on, with the loader's defaults filled in.

    Example:
        >>> folder_key_options({"label_pattern": "(?P<label>.+)", "on_error": "skip"})
        {'label_pattern': '(?P<label>.+)', 'scale': 0.01, 'up': 'y', 'fps': 20.0}
    """
    params = inspect.signature(load_bvh_folder).parameters
    opts = dict(data_options or {})
    out: dict[str, Any] = {}
    for key in FOLDER_KEY_OPTIONS:
        v = opts.get(key, params[key].default)
        if key in ("scale", "fps") and v is not None:
            v = float(v)
        if key == "label_pattern" and not v:
            v = None  # "" = no pattern, as in a config
        out[key] = v
    return out


def split_digest(train: Any, test: Any) -> str:
    """SHA-256 of the clip names with their label and style names of both splits."""

    def rows(clips: Any) -> list[list[Optional[str]]]:
        def name(names: list[str], i: int) -> Optional[str]:
            return names[i] if i >= 0 else None

        return [
            [n, name(clips.label_names, int(y)), name(clips.style_names, int(s))]
            for n, y, s in zip(clips.names, clips.labels, clips.styles)
        ]

    text = json.dumps({"train": rows(train), "test": rows(test)}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def data_version(
    data: str,
    root: Any = None,
    data_options: Optional[Mapping[str, Any]] = None,
    clips: Optional[tuple[Any, Any]] = None,
) -> dict[str, Any]:
    """What the trained evaluator depends on: dataset preprocessing version and split.

    Args:
        data: a :data:`TRAINABLE` dataset name.
        root, data_options: where and how the dataset is read (bvh-folder: its folder and
            loader options; loaded to digest its split unless ``clips`` is given).
        clips: the (train, test) clips when already loaded.

    Returns:
        a JSON-ready dict (Bandai releases: the split file's SHA-256; bvh-folder: the
        parse version, :func:`folder_key_options` and :func:`split_digest`).
    """
    if data not in TRAINABLE:
        raise ValueError(f"data: no trainable evaluator for {data!r}; trainable: {sorted(TRAINABLE)}")
    if data == "bvh-folder":
        train, test = clips or (
            load_dataset(data, split=sp, root=root, **dict(data_options or {})) for sp in ("train", "test")
        )
        return {
            "dataset": data,
            "parse_version": int(folder.PARSE_VERSION),
            "fps": float(train.fps),
            "options": folder_key_options(data_options),
            "split_sha256": split_digest(train, test),
            "recipe_version": RECIPE_VERSION,
            "window": WINDOW,
        }

    split = Path(bandai.RELEASES[data].split_file)
    return {
        "dataset": data,
        "preprocess_version": int(bandai.PREPROCESS_VERSION),
        "fps": float(bandai.TARGET_FPS),
        "split_file": split.name,
        "split_sha256": hashlib.sha256(split.read_bytes()).hexdigest(),
        "recipe_version": RECIPE_VERSION,
        "window": WINDOW,
    }


def _fold_standardisation(model: ActionRecognizer, mean: torch.Tensor, std: torch.Tensor) -> None:
    """Make model(x) compute what it computed on (x - mean) / std."""
    with torch.no_grad():
        w = model.recurrent.weight_ih_l0
        w.div_(std[None, :])
        model.recurrent.bias_ih_l0.sub_(w @ mean)


def train_evaluator(
    data: str = "bandai-namco-2",
    config: Optional[TrainEvaluatorConfig] = None,
    root: Any = None,
    log: Optional[Callable[[str], None]] = None,
    target: str = "action",
    data_options: Optional[Mapping[str, Any]] = None,
) -> tuple[MotionEvaluator, dict[str, Any]]:
    """Train an evaluator on ``data``'s train split; measure accuracy on its test split.

    Args:
        data: dataset name, one of :data:`TRAINABLE` ("bandai-namco-2", "bandai-namco-1",
            "bvh-folder": any folder of labelled BVH files, given as ``root``).
        config: training options.
        root: dataset location (default: the shared data folder).
        log: called with one progress line per epoch.
        target: "action" (the action evaluator) or "style" (recognise the clips' styles).
        data_options: loader options (:func:`flowkit_motion.data.datasets.dataset_options`,
            e.g. ``label_pattern`` of a bvh-folder).

    Returns:
        (evaluator, report) with report keys test_accuracy, test_clips, train_clips,
        seconds, per-epoch history and the config.

    Raises:
        ValueError: ``data`` is not trainable, or the dataset has no labels of ``target``
            (an unlabelled bvh-folder: an evaluator needs labels).

    Example:
        >>> ev, report = train_evaluator("bandai-namco-2")   # doctest: +SKIP
        >>> report["test_accuracy"] > 0.9                     # doctest: +SKIP
    """
    cfg = config or TrainEvaluatorConfig()
    check_target(target)
    if data not in TRAINABLE:
        data_version(data)  # the error naming the trainable datasets
    t_start = time.perf_counter()
    old_threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        train = load_dataset(data, split="train", root=root, **dict(data_options or {}))
        names = list(train.label_names) if target == "action" else list(train.style_names)
        if not names:
            if data == "bvh-folder" and target == "action":
                raise ValueError(
                    f"bvh-folder {train.source}: no labels, and an evaluator needs labels (a labels.csv "
                    "or labels.json in the folder, per-file JSON, or --label-pattern REGEX)"
                )
            raise ValueError(f"target: dataset {data!r} has no {target} labels")
        test = load_dataset(data, split="test", root=root, **dict(data_options or {}))
        other = list(test.label_names) if target == "action" else list(test.style_names)
        if names != other:
            raise ValueError(f"{data}: train and test splits disagree on {target} names")
        version = data_version(data, root, data_options, clips=(train, test))
        preprocess = preprocess_for(data, train.skeleton)
        torch.manual_seed(cfg.seed)
        model = ActionRecognizer(train.skeleton.num_joints * 3, len(names))
        ev = MotionEvaluator(
            model,
            name=data if target == "action" else f"{data}-style",
            skeleton=train.skeleton,
            fps=train.fps,
            length=WINDOW,
            label_names=names,
            preprocess=preprocess,
        )
        x_ref, _ = train.windows(WINDOW, mode="eval")
        ref = ev.prepare(x_ref)
        mean, std = ref.mean((0, 1)), ref.std((0, 1)).clamp_min(1e-3)
        x_test, y_test = test.windows(WINDOW, mode="eval")
        y_test_t = torch.from_numpy(clip_targets(test, target, y_test))

        opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        steps_per_epoch = -(-len(train) // cfg.batch_size)
        sched = torch.optim.lr_scheduler.OneCycleLR(
            opt, cfg.lr, total_steps=cfg.epochs * steps_per_epoch, pct_start=0.15
        )
        rng = np.random.default_rng(cfg.seed)
        gen = torch.Generator().manual_seed(cfg.seed)
        history = []
        lines = Progress(f"{target} evaluator training", cfg.epochs, unit="epoch")  # where stdout is no terminal
        for epoch in range(cfg.epochs):
            xw, yw = train.windows(WINDOW, mode="random", rng=rng)
            x = (ev.prepare(xw) - mean) / std
            y = torch.from_numpy(clip_targets(train, target, yw))
            perm = torch.randperm(len(y), generator=gen)
            model.train()
            loss_sum, correct = 0.0, 0
            for s in range(0, len(y), cfg.batch_size):
                idx = perm[s : s + cfg.batch_size]
                out = model(x[idx])
                loss = F.cross_entropy(out, y[idx])
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
                opt.step()
                sched.step()
                loss_sum += float(loss.detach()) * len(idx)
                correct += int((out.argmax(1) == y[idx]).sum())
            history.append(
                {
                    "epoch": epoch + 1,
                    "loss": loss_sum / len(y),
                    "train_accuracy": correct / len(y),
                    "seconds": time.perf_counter() - t_start,
                }
            )
            if log:
                log(
                    f"[train-evaluator] epoch {epoch + 1}/{cfg.epochs}: loss {loss_sum / len(y):.3f}, "
                    f"train acc {correct / len(y):.3f}, {time.perf_counter() - t_start:.0f} s"
                )
            lines.update(loss=loss_sum / len(y))
        lines.close()
        model.eval()
        _fold_standardisation(model, mean, std)
        logits = ev.logits(x_test)
        acc = float((logits.argmax(1) == y_test_t).double().mean())
        per_class = {}
        for c, name in enumerate(names):
            m = y_test_t == c
            per_class[name] = float((logits.argmax(1)[m] == c).double().mean()) if m.any() else float("nan")
    finally:
        torch.set_num_threads(old_threads)
    seconds = time.perf_counter() - t_start
    report = {
        "test_accuracy": acc,
        "test_clips": int(len(test)),
        "train_clips": int(len(train)),
        "per_class_test_accuracy": per_class,
        "seconds": seconds,
        "history": history,
        "config": asdict(cfg),
    }
    report["target"] = target
    ev.meta = {
        "data": version,
        "version": f"{data}-recipe{RECIPE_VERSION}",
        "test_accuracy": acc,
        "train": report,
        "target": target,
    }
    return ev, report
