"""``load_dataset(name, ...)``: datasets by registry-style name (configs and the CLI use it)."""
from __future__ import annotations

from typing import Callable, Dict, List

from flowkit_motion.data.clips import MotionClips

__all__ = ["load_dataset", "dataset_names", "register_dataset"]

_LOADERS: Dict[str, Callable[..., MotionClips]] = {}


def register_dataset(name: str):
    """Decorator adding a loader ``f(split=..., root=..., **options) -> MotionClips``."""
    def deco(fn):
        if name in _LOADERS:
            raise ValueError(f"dataset {name!r} is already registered")
        _LOADERS[name] = fn
        return fn
    return deco


def dataset_names() -> List[str]:
    """Names accepted by :func:`load_dataset`."""
    _ensure_registered()
    return sorted(_LOADERS)


def load_dataset(name: str, split: str = "all", root=None, **options) -> MotionClips:
    """Load a dataset split as :class:`MotionClips`.

    Args:
        name: "bandai-namco-2" / "bandai-namco-1" (root optional: defaults to
            ../shared/data), "bvh-folder" (root: any folder of .bvh files), "humanact12"
            (root: humanact12poses.pkl or a folder of P..G..R..F..T..A....npy),
            "humanml3d" (root: folder with new_joint_vecs/ and/or new_joints/).
        split: "train", "test" or "all".
        root: data location; options: loader options (e.g. on_error="skip").
    Returns:
        MotionClips.

    Example:
        >>> ds = load_dataset("bandai-namco-2", split="train")  # doctest: +SKIP
        >>> x, y = ds.windows(length=60, mode="random", rng=0)  # doctest: +SKIP
    """
    _ensure_registered()
    try:
        fn = _LOADERS[name]
    except KeyError:
        raise ValueError(f"dataset: unknown name {name!r}; known: {', '.join(dataset_names())}") from None
    return fn(split=split, root=root, **options)


def _ensure_registered() -> None:
    if _LOADERS:
        return
    from flowkit_motion.data import bandai, folder

    register_dataset(bandai.NAME)(bandai.load_bandai)
    register_dataset(bandai.BANDAI_1.name)(bandai.load_bandai1)
    register_dataset(folder.NAME)(folder.load_bvh_folder)
    try:
        from flowkit_motion.data import humanact12, humanml3d
    except ImportError:  # pragma: no cover - modules are part of the package
        return
    register_dataset("humanact12")(humanact12.load_humanact12)
    register_dataset("humanml3d")(humanml3d.load_humanml3d)
