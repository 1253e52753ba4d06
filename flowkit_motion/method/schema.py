"""The shape of a method configuration: which keys exist, what type each holds, and the
error every configuration problem raises.

:data:`SCHEMA` maps each fixed key to its type (``bool``/``int``/``float``/``str``, a
:class:`Choice` of strings) or to a section: a nested table, ``REGISTRY`` (the name and
options of a flowkit registry entry) or ``OPEN`` (options forwarded to a callable, checked
against its signature by :mod:`flowkit_motion.method.validate`).

Example:
    >>> coerce_value(("data", "window"), 60)
    60
    >>> coerce_value(("data", "window"), "60")
    Traceback (most recent call last):
    ...
    flowkit_motion.method.schema.ConfigError: config key 'data.window' must be int, got str '60'
"""

from __future__ import annotations

import difflib
from typing import Any, Iterable, Mapping, Sequence


class ConfigError(ValueError):
    """A configuration file, profile or override is invalid (the message names the key)."""


class Choice:
    """A string key restricted to ``values``."""

    def __init__(self, *values: str) -> None:
        self.values = values

    def __repr__(self) -> str:
        return " | ".join(repr(v) for v in self.values)


REGISTRY = "registry"  # section: name + options of a flowkit registry entry
OPEN = "open"  # section: options forwarded to a callable, checked against its signature

# key -> type (bool/int/float/str/Choice) or a nested dict, REGISTRY or OPEN
SCHEMA: dict[str, Any] = {
    "method": {"name": str, "description": str, "profile": str},
    "data": {
        "name": str,  # dataset name for flowkit_motion.data.load_dataset
        "root": str,  # "" = the loader's default location
        "window": int,  # frames per training / generated sequence
        "cond": Choice("action", "action+style", "style", "none"),  # the drift's condition factors
        "split": str,  # split used for training both stages
        "seed": int,
        # loader options (flowkit_motion.data.datasets.dataset_options); absent = the loader's default
        "label_pattern": str,
        "scale": float,
        "up": Choice("y", "z"),
        "fps": float,
        "on_error": Choice("raise", "skip"),
        "strict": bool,
    },
    "stage1": {
        "preset": str,  # flowkit_motion.vqvae.presets name (VQ-VAE size and schedule)
        "profile": str,  # deprecated spelling of "preset" (renamed by upgrade_config)
        "evaluate": bool,  # measure reconstruction (MPJPE) on the test split after training
        "model": OPEN,  # overrides of the preset's model settings
        "train": OPEN,  # options of flowkit_motion.vqvae.train_vqvae
    },
    "stage2": {
        "latent": Choice("z", "zq"),  # model encoder outputs or their quantised codes
        "snap_to_codebook": bool,  # quantise generated latents before decoding
        "normalize": Choice("channel", "token", "none"),
        "windows_per_clip": int,  # random windows per training clip for latent extraction
        "cond_dropout": float,  # probability of training a row's condition as the null class (guidance)
        "guidance": float,  # classifier-free guidance scale sampling uses by default (1 = plain conditional)
        "coupler": REGISTRY,
        "drift": REGISTRY,
        "objective": REGISTRY,
        "sampler": REGISTRY,
        "train": OPEN,  # flowkit.train.TrainConfig fields
    },
}
TOP_LEVEL_META = ("extends", "profile")

REGISTRY_GROUPS = {
    ("stage2", "coupler"): "couplers",
    ("stage2", "drift"): "drifts",
    ("stage2", "objective"): "objectives",
    ("stage2", "sampler"): "samplers",
}
# drift options the pipeline fills from the data (latent shape, label count)
AUTO_DRIFT_OPTIONS = ("dim", "seq_len", "num_classes")
# options that may be the string "auto": resolved from the training latents at stage 2
AUTO_VALUE_OPTIONS = {("stage2", "objective", "sigma_max"), ("stage2", "sampler", "sigma_max")}


FREE = "free"  # a key inside a registry or open section: checked by its callable

# [stage1.train] keys that are train_vqvae's own arguments; every other key is a
# flowkit.train.TrainConfig field forwarded through its ``train_options``
STAGE1_ARGS = ("max_steps", "epochs", "windows_per_clip")


def is_registry(path: tuple[str, ...]) -> bool:
    return path in REGISTRY_GROUPS


def registry_options(section: Mapping[str, Any]) -> dict[str, Any]:
    """The options of a registry section (everything except ``name``)."""
    return {k: v for k, v in section.items() if k != "name"}


def schema_at(path: Sequence[str]) -> Any:
    """The schema entry at ``path``: a type, a dict, REGISTRY/OPEN, FREE, or None (unknown)."""
    node: Any = SCHEMA
    for key in path:
        if node in (REGISTRY, OPEN):
            return FREE
        if not isinstance(node, dict):
            return None
        node = node.get(key, None)
        if node is None:
            return None
    return node


def closest_hint(key: str, options: Iterable[str], prefix: str = "") -> str:
    close = difflib.get_close_matches(key, list(options), n=1, cutoff=0.5)
    return f" (did you mean {prefix + close[0]!r}?)" if close else ""


def inside_free_section(path: Sequence[str]) -> bool:
    """True when ``path`` lies inside a registry or open section (options free-form here)."""
    return schema_at(path) == FREE


def coerce_value(path: Sequence[str], value: Any) -> Any:
    """Check a fixed key's value type (int accepted for float keys); others pass through."""
    expected = schema_at(path)
    key = ".".join(path)
    if expected in (REGISTRY, OPEN) or isinstance(expected, dict):
        raise ConfigError(f"config key {key!r} is a section; set one of its keys (e.g. {key}.name=...)")
    if expected in (None, FREE):
        return value
    if isinstance(expected, Choice):
        if value not in expected.values:
            raise ConfigError(f"config key {key!r} must be one of {expected}, got {value!r}")
        return value
    if expected is bool:
        ok = isinstance(value, bool)
    elif expected is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif expected is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    else:
        ok = isinstance(value, expected)
    if not ok:
        raise ConfigError(f"config key {key!r} must be {expected.__name__}, got {type(value).__name__} {value!r}")
    return value


__all__ = [
    "AUTO_DRIFT_OPTIONS",
    "AUTO_VALUE_OPTIONS",
    "Choice",
    "ConfigError",
    "FREE",
    "OPEN",
    "REGISTRY",
    "REGISTRY_GROUPS",
    "SCHEMA",
    "STAGE1_ARGS",
    "TOP_LEVEL_META",
    "closest_hint",
    "coerce_value",
    "inside_free_section",
    "is_registry",
    "registry_options",
    "schema_at",
]
