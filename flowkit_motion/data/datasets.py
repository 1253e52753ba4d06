"""``load_dataset(name, ...)``: datasets by name (configs and the CLI use it).

The names are a :class:`flowkit.registry.Registry` (:data:`DATASETS`) holding the built-in
loaders from import on, so a loader registered with :func:`register_dataset` joins them.
"""

from __future__ import annotations

from typing import Any, Callable, Dict, List, Mapping

from flowkit.registry import Registry
from flowkit_motion.data import bandai, folder, humanact12, humanml3d
from flowkit_motion.data.clips import MotionClips

__all__ = ["DATASETS", "load_dataset", "dataset_names", "register_dataset", "dataset_options"]

DATASETS = Registry(None, "dataset")


def register_dataset(name: str) -> Callable[[Callable[..., MotionClips]], Callable[..., MotionClips]]:
    """Decorator adding a loader ``f(split=..., root=..., **options) -> MotionClips``.

    Args:
        name: the dataset name (``data.name`` of a config, ``--data`` of the CLI).

    Returns:
        The decorator (it returns the loader unchanged).

    Raises:
        ValueError: ``name`` is already registered.

    Example:
        >>> @register_dataset("my-mocap")  # doctest: +SKIP
        ... def load_my_mocap(split="all", root=None, **options):
        ...     return load_dataset("bvh-folder", split=split, root=root or "~/mocap", **options)
        >>> {"bandai-namco-2", "bvh-folder"} <= set(dataset_names())  # the built-ins stay
        True
    """
    return DATASETS.register(name)


def dataset_names() -> List[str]:
    """Names accepted by :func:`load_dataset`."""
    return DATASETS.names()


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

    Raises:
        flowkit.registry.UnknownNameError: an unknown name (a ``ValueError``).

    Example:
        >>> ds = load_dataset("bandai-namco-2", split="train")  # doctest: +SKIP
        >>> x, y = ds.windows(length=60, mode="random", rng=0)  # doctest: +SKIP
    """
    return DATASETS.get(name)(split=split, root=root, **options)


# config key -> the datasets whose loaders take it
_OPTION_KEYS = {
    "label_pattern": ("bvh-folder",),
    "scale": ("bvh-folder",),
    "up": ("bvh-folder",),
    "fps": ("bvh-folder",),
    "strict": ("bvh-folder", "bandai-namco-1", "bandai-namco-2"),
    "on_error": ("bvh-folder", "bandai-namco-1", "bandai-namco-2", "humanact12", "humanml3d"),
}


def dataset_options(data: Mapping[str, Any]) -> Dict[str, Any]:
    """Loader options of a config's ``[data]`` section (keys absent there keep the loader's default).

    Args:
        data: the section (``name`` and any of label_pattern, scale, up, fps, strict, on_error).
    Returns:
        keyword arguments for :func:`load_dataset`.
    Raises:
        ValueError: an option set for a dataset whose loader does not take it.

    Example:
        >>> dataset_options({"name": "bvh-folder", "root": "x", "label_pattern": "(?P<label>.+)", "up": "z"})
        {'label_pattern': '(?P<label>.+)', 'up': 'z'}
    """
    out: Dict[str, Any] = {}
    for key, names in _OPTION_KEYS.items():
        if key not in data:
            continue
        if data["name"] not in names:
            raise ValueError(f"data.{key}: applies to {', '.join(names)}, not dataset {data['name']!r}")
        v = data[key]
        if key == "label_pattern" and not v:
            continue  # "" = no pattern
        out[key] = v
    return out


register_dataset(bandai.NAME)(bandai.load_bandai)
register_dataset(bandai.BANDAI_1.name)(bandai.load_bandai1)
register_dataset(folder.NAME)(folder.load_bvh_folder)
register_dataset("humanact12")(humanact12.load_humanact12)
register_dataset("humanml3d")(humanml3d.load_humanml3d)
