"""Method configurations: TOML files that name flowkit parts, with profiles and overrides.

A configuration is a nested dict read from ``flowkit_motion/configs/<name>.toml`` (or any
TOML path). It names registry entries and their options; there is no per-method code.
Resolution order (later wins):

1. the ``extends = "<parent>"`` chain (parent first),
2. ``[profile.<name>]`` of the chosen profile (parent profiles merged in),
3. explicit arguments (``data=``, ``cond=``),
4. ``--set key=value`` overrides, in order.

Merge rule for the four registry sections (``stage2.coupler``, ``stage2.drift``,
``stage2.objective``, ``stage2.sampler``): when a later layer changes ``name``, the
section is *replaced* (the old entry's options would not fit the new one), otherwise
options are merged key by key. So ``--set stage2.sampler.name=euler --set
stage2.sampler.steps=1`` gives exactly ``euler(steps=1)``.

Which keys exist and what they hold is :mod:`flowkit_motion.method.schema`; the resolved
config is checked by :func:`flowkit_motion.method.validate.validate`. Every error is a
:class:`~flowkit_motion.method.schema.ConfigError` (a ``ValueError``) naming the key and,
for a typo, the closest valid key.

Example:
    >>> from flowkit_motion.method.config import load_config
    >>> cfg = load_config("dsdfm", profile="cpu-quick", overrides=["stage2.sampler.eta=0.5"])
    >>> cfg["stage2"]["sampler"]["eta"]
    0.5
"""

from __future__ import annotations

import copy
import json
import os
import tomllib
import warnings
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

from flowkit.fileio import atomic_write_text
from flowkit.options import OptionError
from flowkit.registry import unknown_name
from flowkit.tomlio import dumps as toml_dumps
from flowkit_motion.method.schema import (
    ConfigError,
    closest_hint,
    coerce_value,
    inside_free_section,
    is_registry,
    schema_at,
)
from flowkit_motion.method.validate import validate

CONFIG_DIR = Path(__file__).resolve().parent / "configs"


# -- file helpers ------------------------------------------------------------------------
def available_configs() -> list[str]:
    """Names of the configurations shipped with the package."""
    return sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))


def config_path(name_or_path: str | os.PathLike) -> Path:
    """Resolve a shipped config name (``"dsdfm"``) or a path to a ``.toml`` file.

    Raises:
        ConfigError: unknown name (lists the shipped ones and the closest match).
    """
    text = str(name_or_path)
    path = Path(text)
    if path.suffix == ".toml" or os.sep in text:
        if not path.is_file():
            raise ConfigError(f"config file {path} does not exist")
        return path
    path = CONFIG_DIR / f"{text}.toml"
    if not path.is_file():
        raise ConfigError(str(unknown_name("config", text, available_configs())))
    return path


def read_toml(path: str | os.PathLike) -> dict[str, Any]:
    """Parse a TOML file; syntax errors name the file."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from exc


# -- merging -----------------------------------------------------------------------------
def merge(base: Mapping[str, Any], over: Mapping[str, Any], path: tuple[str, ...] = ()) -> dict[str, Any]:
    """Deep-merge ``over`` into a copy of ``base`` (registry sections replaced on a new name)."""
    out = copy.deepcopy(dict(base))
    for key, value in over.items():
        sub = path + (key,)
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            if is_registry(sub) and "name" in value and value["name"] != out[key].get("name"):
                out[key] = copy.deepcopy(dict(value))
            else:
                out[key] = merge(out[key], value, sub)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _read_chain(path: Path, seen: tuple[Path, ...] = ()) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """(body, profiles) of a config after following its ``extends`` chain."""
    if path.resolve() in seen:
        chain = " -> ".join(str(p) for p in seen + (path,))
        raise ConfigError(f"config 'extends' forms a cycle: {chain}")
    raw = read_toml(path)
    profiles = raw.pop("profile", {})
    if not isinstance(profiles, Mapping) or any(not isinstance(v, Mapping) for v in profiles.values()):
        raise ConfigError(f"{path}: [profile.<name>] tables expected under 'profile'")
    parent = raw.pop("extends", None)
    if parent is None:
        return raw, {k: dict(v) for k, v in profiles.items()}
    if not isinstance(parent, str):
        raise ConfigError(f"{path}: 'extends' must be a config name, got {parent!r}")
    parent_path = (
        config_path(parent) if os.sep not in parent and not parent.endswith(".toml") else (path.parent / parent)
    )
    base, base_profiles = _read_chain(parent_path, seen + (path.resolve(),))
    merged_profiles = dict(base_profiles)
    for name, body in profiles.items():
        merged_profiles[name] = merge(merged_profiles.get(name, {}), body)
    return merge(base, raw), merged_profiles


# -- overrides ---------------------------------------------------------------------------
def parse_value(text: str) -> Any:
    """A ``--set`` value: a TOML literal (``3``, ``0.1``, ``true``, ``"x"``, ``[1, 2]``) or a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _all_keys(cfg: Mapping[str, Any], prefix: str = "") -> list[str]:
    keys = []
    for k, v in cfg.items():
        full = f"{prefix}{k}"
        keys.append(full)
        if isinstance(v, Mapping):
            keys.extend(_all_keys(v, full + "."))
    return keys


def set_key(cfg: dict[str, Any], assignment: str) -> dict[str, Any]:
    """Apply one ``key.path=value`` override in place and return ``cfg``.

    Fixed keys must exist in :data:`~flowkit_motion.method.schema.SCHEMA` (unknown -> error naming the closest key);
    new keys are allowed inside registry and open sections (their callables check them).

    Raises:
        ConfigError: no ``=``, an unknown key, or a value of the wrong type.
    """
    if "=" not in assignment:
        raise ConfigError(f"override {assignment!r} must look like key.path=value (e.g. stage2.sampler.steps=50)")
    key, _, text = assignment.partition("=")
    key = key.strip()
    parts = tuple(p for p in key.split("."))
    if not key or any(not p for p in parts):
        raise ConfigError(f"override {assignment!r}: empty key")
    value = parse_value(text.strip())
    node: Any = cfg
    for i, part in enumerate(parts[:-1]):
        sub = parts[: i + 1]
        schema = schema_at(sub)
        if part not in node:
            if schema is None and not inside_free_section(sub):
                raise ConfigError(f"unknown config key {key!r}{closest_hint(key, _all_keys(cfg))}")
            node[part] = {}
        node = node[part]
        if not isinstance(node, dict):
            raise ConfigError(f"override {key!r}: {'.'.join(sub)} is a value, not a section")
    leaf = parts[-1]
    section = parts[:-1]
    if is_registry(section) and leaf == "name" and node.get("name") != value:
        node.clear()  # a new entry: the old one's options do not apply
    elif not inside_free_section(parts) and schema_at(parts) is None:
        raise ConfigError(f"unknown config key {key!r}{closest_hint(key, _all_keys(cfg))}")
    node[leaf] = coerce_value(parts, value)
    return cfg


def profiles_of(name_or_path: str | os.PathLike) -> list[str]:
    """Profile names a config defines (including inherited ones)."""
    _, profiles = _read_chain(config_path(name_or_path))
    return sorted(profiles)


def load_config(
    name_or_path: str | os.PathLike,
    profile: Optional[str] = None,
    overrides: Sequence[str] = (),
    *,
    data: Optional[str] = None,
    cond: Optional[str] = None,
    deep: bool = True,
) -> dict[str, Any]:
    """Read, resolve and validate a method configuration.

    Args:
        name_or_path: shipped name (``"dsdfm"``, ``"vpsde"``...) or path to a TOML file.
        profile: ``[profile.<name>]`` to apply (``None``: the base settings = paper).
        overrides: ``"key.path=value"`` strings, applied in order after the profile.
        data: dataset name (sets ``data.name``).
        cond: ``"action"``, ``"action+style"``, ``"style"`` or ``"none"`` (sets ``data.cond``).
        deep: check registry/open-section options against their callables.

    Returns:
        The resolved config (a plain nested dict); ``method.profile`` records the profile.

    Raises:
        ConfigError: unknown config, profile or key, or a badly typed value.

    Example:
        >>> cfg = load_config("vpsde", profile="cpu-quick", cond="none")
        >>> cfg["stage2"]["objective"]["name"], cfg["data"]["cond"]
        ('dsm_vp', 'none')
    """
    path = config_path(name_or_path)
    body, profiles = _read_chain(path)
    if profile is not None:
        if profile not in profiles:
            close = closest_hint(profile, profiles)
            raise ConfigError(
                f"config {path.stem!r} has no profile {profile!r}{close};"
                f" profiles: {', '.join(sorted(profiles)) or '(none)'}"
            )
        body = merge(body, profiles[profile])
    body.setdefault("method", {})
    body["method"].setdefault("name", path.stem)
    body["method"]["profile"] = profile or "base"
    if data is not None:
        set_key(body, f"data.name={json.dumps(data)}")
    if cond is not None:
        set_key(body, f"data.cond={json.dumps(cond)}")
    for item in overrides:
        set_key(body, item)
    body = upgrade_config(body)
    validate(body, deep=deep)
    return body


def upgrade_config(cfg: dict[str, Any], warn: bool = True) -> dict[str, Any]:
    """Rename keys of older configs in place (``stage1.profile`` -> ``stage1.preset``) and return ``cfg``.

    Args:
        cfg: a config dict (read from a file, a run folder or built by hand).
        warn: emit a DeprecationWarning for each old key (off for run folders, which are
            not edited by hand).

    Example:
        >>> upgrade_config({"stage1": {"profile": "cpu-quick"}}, warn=False)
        {'stage1': {'preset': 'cpu-quick'}}
    """
    stage1 = cfg.get("stage1")
    if isinstance(stage1, dict) and "profile" in stage1:
        if warn:
            warnings.warn(
                "config key 'stage1.profile' is deprecated; use 'stage1.preset'", DeprecationWarning, stacklevel=3
            )
        stage1["preset"] = stage1.pop("profile")  # the later layer set it: it wins
    return cfg


# -- writing -----------------------------------------------------------------------------
def dumps(cfg: Mapping[str, Any]) -> str:
    """A resolved config as TOML text (tables for nested dicts; reads back equal), by :mod:`flowkit.tomlio`.

    Raises:
        ConfigError: a value TOML cannot hold (NaN, infinity, ...), naming its key.
    """
    try:
        return toml_dumps(cfg)
    except OptionError as exc:
        raise ConfigError(f"config key {exc}") from exc


def save_config(cfg: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """Write ``cfg`` as TOML atomically (temp file + rename); returns the path."""
    return atomic_write_text(path, "# resolved flowkit_motion config (written by the pipeline)\n" + dumps(cfg))


__all__ = [
    "available_configs",
    "config_path",
    "dumps",
    "load_config",
    "merge",
    "parse_value",
    "profiles_of",
    "read_toml",
    "save_config",
    "set_key",
    "upgrade_config",
]
