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

Three kinds of keys are checked:

* fixed keys (``data.window``, ``stage2.latent``, ...) against :data:`SCHEMA` (type and
  allowed values),
* registry options against the factory's signature (:func:`flowkit.options.check_options`),
  less the options the pipeline fills itself (the drift's shapes, ``"auto"`` values),
* open sections (``stage1.model``, ``stage1.train``, ``stage2.train``) against the
  options of what receives them (:data:`OPEN_TARGETS`, built from the real signatures),
* the objective/sampler pair by what each declares (:func:`flowkit.fit.check_fit`).

Every error is a :class:`ConfigError` (a ``ValueError``) naming the key and, for a
typo, the closest valid key.

Example:
    >>> from flowkit_motion.method.config import load_config
    >>> cfg = load_config("dsdfm", profile="cpu-quick", overrides=["stage2.sampler.eta=0.5"])
    >>> cfg["stage2"]["sampler"]["eta"]
    0.5
"""

from __future__ import annotations

import copy
import difflib
import json
import os
import tomllib
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Optional, Sequence

CONFIG_DIR = Path(__file__).resolve().parent / "configs"


class ConfigError(ValueError):
    """A configuration file, profile or override is invalid (the message names the key)."""


# -- schema ----------------------------------------------------------------------------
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
        names = available_configs()
        close = difflib.get_close_matches(text, names, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ConfigError(f"unknown config {text!r}{hint} available: {', '.join(names)}")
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
def _is_registry(path: tuple[str, ...]) -> bool:
    return path in REGISTRY_GROUPS


def merge(base: Mapping[str, Any], over: Mapping[str, Any], path: tuple[str, ...] = ()) -> dict[str, Any]:
    """Deep-merge ``over`` into a copy of ``base`` (registry sections replaced on a new name)."""
    out = copy.deepcopy(dict(base))
    for key, value in over.items():
        sub = path + (key,)
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            if _is_registry(sub) and "name" in value and value["name"] != out[key].get("name"):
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


FREE = "free"  # a key inside a registry or open section: checked by its callable


def _schema_at(path: Sequence[str]) -> Any:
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


def _closest(key: str, options: Iterable[str], prefix: str = "") -> str:
    close = difflib.get_close_matches(key, list(options), n=1, cutoff=0.5)
    return f" (did you mean {prefix + close[0]!r}?)" if close else ""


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

    Fixed keys must exist in :data:`SCHEMA` (unknown -> error naming the closest key);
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
        schema = _schema_at(sub)
        if part not in node:
            if schema is None and not _inside_free_section(sub):
                raise ConfigError(f"unknown config key {key!r}{_closest(key, _all_keys(cfg))}")
            node[part] = {}
        node = node[part]
        if not isinstance(node, dict):
            raise ConfigError(f"override {key!r}: {'.'.join(sub)} is a value, not a section")
    leaf = parts[-1]
    section = parts[:-1]
    if _is_registry(section) and leaf == "name" and node.get("name") != value:
        node.clear()  # a new entry: the old one's options do not apply
    elif not _inside_free_section(parts) and _schema_at(parts) is None:
        raise ConfigError(f"unknown config key {key!r}{_closest(key, _all_keys(cfg))}")
    node[leaf] = _coerce(parts, value)
    return cfg


def _inside_free_section(path: Sequence[str]) -> bool:
    """True when ``path`` lies inside a registry or open section (options free-form here)."""
    return _schema_at(path) == FREE


def _coerce(path: Sequence[str], value: Any) -> Any:
    """Check a fixed key's value type (int accepted for float keys); others pass through."""
    expected = _schema_at(path)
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


# -- validation --------------------------------------------------------------------------
def _check_fixed(cfg: Mapping[str, Any], schema: Mapping[str, Any], path: tuple[str, ...]) -> None:
    for key, value in cfg.items():
        sub = path + (key,)
        full = ".".join(sub)
        if key not in schema:
            raise ConfigError(
                f"unknown config key {full!r}{_closest(key, schema, '.'.join(path) + '.' if path else '')}"
            )
        expected = schema[key]
        if isinstance(expected, dict):
            if not isinstance(value, Mapping):
                raise ConfigError(f"config key {full!r} must be a table [{full}]")
            _check_fixed(value, expected, sub)
        elif expected in (REGISTRY, OPEN):
            if not isinstance(value, Mapping):
                raise ConfigError(f"config key {full!r} must be a table [{full}]")
        else:
            _coerce(sub, value)


def _registry(group: str) -> Any:
    import importlib

    return importlib.import_module(f"flowkit.{group}")


def _check_options(spec: Any, options: Mapping[str, Any], where: str) -> None:
    """``options`` against ``spec`` (anything :func:`flowkit.options.spec_from` takes)."""
    from flowkit.options import OptionError, check_options

    try:
        check_options(dict(options), spec, where)
    except OptionError as exc:
        raise ConfigError(str(exc)) from exc


def registry_options(section: Mapping[str, Any]) -> dict[str, Any]:
    """The options of a registry section (everything except ``name``)."""
    return {k: v for k, v in section.items() if k != "name"}


def validate(cfg: Mapping[str, Any], deep: bool = True) -> None:
    """Check every key of a resolved config.

    Args:
        cfg: a resolved config (after profiles and overrides).
        deep: also check registry options and open sections against the callables that
            receive them (imports flowkit / flowkit_motion modules when available).

    Raises:
        ConfigError: the first invalid key, named.
    """
    for required in ("data", "stage1", "stage2"):
        if required not in cfg:
            raise ConfigError(f"config has no [{required}] section")
    body = {k: v for k, v in cfg.items()}
    _check_fixed(body, SCHEMA, ())
    p_drop = cfg["stage2"].get("cond_dropout", 0.0)
    if not 0.0 <= p_drop < 1.0:
        raise ConfigError(f"config key 'stage2.cond_dropout' must be a probability in [0, 1), got {p_drop!r}")
    w = cfg["stage2"].get("guidance", 1.0)
    if not 0.0 <= w < float("inf"):
        raise ConfigError(f"config key 'stage2.guidance' must be a finite number >= 0, got {w!r}")
    if w != 1.0 and cfg["data"].get("cond") == "none":
        raise ConfigError(
            "config key 'stage2.guidance' needs a conditional run (data.cond = 'none' has no condition "
            "to guide; valid: 1.0)"
        )
    for (s, sec), group in REGISTRY_GROUPS.items():
        section = cfg[s].get(sec)
        where = f"{s}.{sec}"
        if section is None:
            raise ConfigError(f"config has no [{where}] section (needs at least name = ...)")
        name = section.get("name")
        if not isinstance(name, str):
            raise ConfigError(f"config key '{where}.name' must name a {group[:-1]} entry, got {name!r}")
        if sec == "drift":
            auto = [k for k in AUTO_DRIFT_OPTIONS if k in section]
            if auto:
                raise ConfigError(
                    f"config key '{where}.{auto[0]}' is set by the pipeline from the latents and labels; remove it"
                )
        if not deep:
            continue
        reg = _registry(group)
        try:
            factory = reg.get(name)
        except KeyError as exc:
            raise ConfigError(f"config key '{where}.name': {exc.args[0]}") from None
        from flowkit.options import spec_from

        opts = registry_options(section)
        # what the pipeline fills in later is neither given nor required here
        later = [o for o in opts if (s, sec, o) in AUTO_VALUE_OPTIONS and opts[o] == "auto"]
        later += list(AUTO_DRIFT_OPTIONS) if sec == "drift" else []
        _check_options(
            spec_from(factory).without(*later),
            {k: v for k, v in opts.items() if k not in later},
            f"config [{where}] {name!r}",
        )
    for key in ("num_joints", "frames"):
        if key in cfg["stage1"].get("model", {}):
            raise ConfigError(
                f"config key 'stage1.model.{key}' is set by the pipeline from the data "
                "(skeleton, data.window); remove it"
            )
    if deep:
        check_compatible(cfg)
        for (s, sec), target in OPEN_TARGETS.items():
            spec = target()
            if spec is not None and sec in cfg[s]:
                _check_options(spec, cfg[s][sec], f"config [{s}.{sec}]")


def check_compatible(cfg: Mapping[str, Any], sampler: Optional[str] = None) -> None:
    """Refuse an objective/sampler pair that cannot work together (both named in the message).

    Decided by what each declares (:func:`flowkit.fit.check_fit`): score objectives
    (``dsm_vp``, ``dsm_ve``) learn a score that only the reverse SDE of the same family
    integrates; a drift objective's velocity is what every other sampler integrates.

    Raises:
        ConfigError: the pair does not fit (lists the samplers that do).
    """
    from flowkit.fit import check_fit

    objective = cfg["stage2"]["objective"]["name"]
    sampler = sampler or cfg["stage2"]["sampler"]["name"]
    try:
        check_fit(objective, sampler)
    except ValueError as exc:
        raise ConfigError(f"incompatible config: {exc}") from exc


def _train_config_target() -> Optional[Any]:
    try:
        from flowkit.train.config import TrainConfig
    except ImportError:
        return None
    return TrainConfig


# [stage1.train] keys that are train_vqvae's own arguments; every other key is a
# flowkit.train.TrainConfig field forwarded through its ``train_options``
STAGE1_ARGS = ("max_steps", "epochs", "windows_per_clip")


def _train_vqvae_target() -> Optional[Any]:
    try:
        from flowkit.options import spec_from
        from flowkit.train.config import TrainConfig
        from flowkit_motion.vqvae.train import train_vqvae
    except ImportError:
        return None
    return spec_from(TrainConfig).merge(spec_from(train_vqvae).only(*STAGE1_ARGS))


def _stage1_model_target() -> Optional[Any]:
    # build_vqvae takes **overrides; the options it forwards are MotionVQVAE's, less the
    # shapes the pipeline passes itself
    try:
        from flowkit.options import spec_from
        from flowkit_motion.vqvae import MotionVQVAE
    except ImportError:
        return None
    return spec_from(MotionVQVAE).without("num_joints", "frames")


# open section -> the option spec of what receives it (None when that module is missing)
OPEN_TARGETS: dict[tuple[str, str], Callable[[], Optional[Any]]] = {
    ("stage2", "train"): _train_config_target,
    ("stage1", "train"): _train_vqvae_target,
    ("stage1", "model"): _stage1_model_target,
}


# -- public entry points -----------------------------------------------------------------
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
            close = _closest(profile, profiles)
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
            import warnings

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
    from flowkit.options import OptionError
    from flowkit.tomlio import dumps as toml_dumps

    try:
        return toml_dumps(cfg)
    except OptionError as exc:
        raise ConfigError(f"config key {exc}") from exc


def save_config(cfg: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """Write ``cfg`` as TOML atomically (temp file + rename); returns the path."""
    from flowkit.fileio import atomic_write_text  # flowkit imports torch: not at import time

    return atomic_write_text(path, "# resolved flowkit_motion config (written by the pipeline)\n" + dumps(cfg))


__all__ = [
    "ConfigError",
    "SCHEMA",
    "available_configs",
    "check_compatible",
    "config_path",
    "dumps",
    "load_config",
    "merge",
    "parse_value",
    "profiles_of",
    "read_toml",
    "registry_options",
    "save_config",
    "set_key",
    "upgrade_config",
    "validate",
]
