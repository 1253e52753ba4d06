"""The one check of a method configuration, in two depths.

:func:`validate` (run by :func:`~flowkit_motion.method.config.load_config`) checks the
keys: fixed keys against :data:`~flowkit_motion.method.schema.SCHEMA` (type and allowed
values), registry options against the factory's signature
(:func:`flowkit.options.check_options`, less the options the pipeline fills itself: the
drift's shapes, ``"auto"`` values), open sections (``stage1.model``, ``stage1.train``,
``stage2.train``) against what receives them (:data:`OPEN_TARGETS`), and the
objective/sampler pair by what each declares (:func:`flowkit.fit.check_fit`). It raises
the first problem.

:func:`preflight` (run by :func:`~flowkit_motion.method.train.train_run` before anything is
written) checks the *values* the way the parts themselves would, by building them: the
VQ-VAE on the ``meta`` device (shapes without memory or time), both stages'
:class:`flowkit.train.TrainConfig`, the stage-2 drift (again on ``meta``), objective,
coupler and sampler through their factories. It collects every problem and reports them
at once, each naming its key.

Every error is a :class:`~flowkit_motion.method.schema.ConfigError` (a ``ValueError``)
naming the key and, for a typo, the closest valid key.

Example:
    >>> from flowkit_motion.method.config import load_config
    >>> cfg = load_config("dsdfm", profile="tiny", overrides=["stage2.train.lr=-1", "stage2.sampler.steps=0"])
    >>> try:
    ...     preflight(cfg)
    ... except ValueError as exc:
    ...     print(str(exc).split(": ", 1)[0])
    config has 2 problems
"""

from __future__ import annotations

import copy
from typing import Any, Callable, Mapping, Optional

import torch

import flowkit
from flowkit.options import OptionError, check_options, spec_from
from flowkit.train.config import TrainConfig
from flowkit_motion.method.schema import (
    AUTO_DRIFT_OPTIONS,
    AUTO_VALUE_OPTIONS,
    OPEN,
    REGISTRY,
    REGISTRY_GROUPS,
    SCHEMA,
    STAGE1_ARGS,
    ConfigError,
    closest_hint,
    coerce_value,
    registry_options,
)
from flowkit_motion.method.stage1 import stage1_arguments
from flowkit_motion.method.stage2 import (
    build_model,
    build_part,
    check_compatible,
    cond_factors,
    sampler_for,
    train_config,
)
from flowkit_motion.vqvae.model import MotionVQVAE
from flowkit_motion.vqvae.presets import build_vqvae, get_preset
from flowkit_motion.vqvae.train import preset_train_config, train_vqvae


# -- keys ------------------------------------------------------------------------------
def _check_fixed(cfg: Mapping[str, Any], schema: Mapping[str, Any], path: tuple[str, ...]) -> None:
    for key, value in cfg.items():
        sub = path + (key,)
        full = ".".join(sub)
        if key not in schema:
            raise ConfigError(
                f"unknown config key {full!r}{closest_hint(key, schema, '.'.join(path) + '.' if path else '')}"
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
            coerce_value(sub, value)


def _check_options(spec: Any, options: Mapping[str, Any], where: str) -> None:
    """``options`` against ``spec`` (anything :func:`flowkit.options.spec_from` takes)."""
    try:
        check_options(dict(options), spec, where)
    except OptionError as exc:
        raise ConfigError(str(exc)) from exc


def validate(cfg: Mapping[str, Any], deep: bool = True) -> None:
    """Check every key of a resolved config.

    Args:
        cfg: a resolved config (after profiles and overrides).
        deep: also check registry options and open sections against the callables that
            receive them.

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
        if sec == "coupler" and "pool_steps" in section:
            # the pool is the trainer's (which batches are solved together), not a coupler's
            raise ConfigError(
                "config key 'stage2.coupler.pool_steps' is a training option: set stage2.train.pool_steps instead"
            )
        if not deep:
            continue
        try:
            factory = getattr(flowkit, group).get(name)
        except KeyError as exc:
            raise ConfigError(f"config key '{where}.name': {exc.args[0]}") from None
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
            if sec in cfg[s]:
                _check_options(target(), cfg[s][sec], f"config [{s}.{sec}]")


def _train_config_target() -> Any:
    return TrainConfig


def _train_vqvae_target() -> Any:
    return spec_from(TrainConfig).merge(spec_from(train_vqvae).only(*STAGE1_ARGS))


def _stage1_model_target() -> Any:
    # build_vqvae takes **overrides; the options it forwards are MotionVQVAE's, less the
    # shapes the pipeline passes itself
    return spec_from(MotionVQVAE).without("num_joints", "frames")


# open section -> the option spec of what receives it
OPEN_TARGETS: dict[tuple[str, str], Callable[[], Any]] = {
    ("stage2", "train"): _train_config_target,
    ("stage1", "train"): _train_vqvae_target,
    ("stage1", "model"): _stage1_model_target,
}


# -- values -----------------------------------------------------------------------------
# placeholders for what only the data fixes (the checks concern the config's own values)
_PLACEHOLDER_JOINTS = 21
_PLACEHOLDER_CLASSES = 2


def _message(exc: BaseException) -> str:
    return exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)


def _each_key(build: Any, options: Mapping[str, Any], where: str) -> list[str]:
    """Problems of ``build(options)``, one per bad key: a config class stops at its first
    bad field, so each key is also tried alone to name every bad one at once."""
    try:
        build(dict(options))
        return []
    except (ValueError, TypeError) as exc:
        first = _message(exc)
    found = []
    for key, value in options.items():
        try:
            build({key: value})
        except (ValueError, TypeError) as exc:
            found.append(_message(exc))
    found = found or [first]
    return [f"{where} {m[len(where) :].lstrip(': ')}" if m.startswith(where) else f"{where} {m}" for m in found]


def problems(cfg: Mapping[str, Any], num_joints: Optional[int] = None, num_classes: Optional[int] = None) -> list[str]:
    """Every value problem of ``cfg``, one string per problem naming its section.

    Args:
        cfg: a resolved config (:func:`flowkit_motion.method.config.load_config`).
        num_joints: joints of the data, when known (else a placeholder).
        num_classes: action count, when known (else a placeholder for conditional runs).

    Returns:
        The problems found (empty when the config can train).
    """
    found: list[str] = []
    s1, s2, data = cfg["stage1"], cfg["stage2"], cfg["data"]
    latent_shape: Optional[tuple[int, int]] = None
    try:
        prof = get_preset(s1["preset"])
    except (ValueError, KeyError) as exc:
        found.append(f"stage1.preset: {_message(exc)}")
        prof = None
    if prof is not None:
        options = dict(s1.get("model", {}))
        joints = num_joints or _PLACEHOLDER_JOINTS
        if {**prof.model, **options}.get("output") == "body" and "parents" not in options:
            # a body decoder's skeleton comes from the data when training starts; a chain
            # of as many joints checks everything else
            options.update(parents=[-1, *range(joints - 1)], rest_offsets=[[0.0, 0.1, 0.0]] * joints)
        try:
            with torch.device("meta"):
                vq = build_vqvae(s1["preset"], num_joints=joints, frames=data["window"], **options)
            latent_shape = (data["window"] // vq.downsample, vq.code_dim)
        except (ValueError, TypeError) as exc:
            found.append(f"[stage1.model] {_message(exc)}")
        args, options = stage1_arguments(cfg, progress=False, device=None)
        k = args.get("windows_per_clip", prof.windows_per_clip)
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            found.append(f"[stage1.train] windows_per_clip must be a positive integer, got {k!r}")
        else:
            changes = dict(seed=data["seed"], **options)
            if args.get("max_steps") is not None or args.get("epochs") is not None:
                changes.update(max_steps=args.get("max_steps"), epochs=args.get("epochs"))
            found += _each_key(lambda opts: preset_train_config(prof, k, **opts), changes, "[stage1.train]")
    wpc = s2.get("windows_per_clip")
    if isinstance(wpc, bool) or not isinstance(wpc, int) or wpc < 1:
        found.append(f"stage2.windows_per_clip must be a positive integer, got {wpc!r}")
    s2_train = {**s2["train"], "progress": False}
    found += _each_key(lambda opts: train_config({"stage2": {"train": opts}}), s2_train, "[stage2.train]")
    # "auto" options are measured on the latents later: any number of the right type checks the rest
    filled = copy.deepcopy(dict(cfg))
    for sec in ("objective", "sampler"):
        if filled["stage2"][sec].get("sigma_max") == "auto":
            filled["stage2"][sec]["sigma_max"] = 50.0
    factors = cond_factors(cfg)
    classes: Any = None
    if factors:
        classes = num_classes or (_PLACEHOLDER_CLASSES if len(factors) == 1 else (_PLACEHOLDER_CLASSES,) * len(factors))
    if latent_shape is not None:
        try:
            with torch.device("meta"):
                build_model(filled, latent_shape, classes)
        except (ValueError, TypeError, KeyError) as exc:
            found.append(f"[stage2.drift] {_message(exc)}")
    for part in ("objective", "coupler"):
        try:
            build_part(filled, part)
        except (ValueError, TypeError, KeyError) as exc:
            msg = _message(exc)
            found.append(msg if msg.startswith(f"[stage2.{part}]") else f"[stage2.{part}] {msg}")
    try:
        sampler_for(filled)
    except (ValueError, TypeError, KeyError) as exc:
        msg = _message(exc)
        found.append(msg if msg.startswith("[stage2.sampler]") else f"[stage2.sampler] {msg}")
    return found


def preflight(cfg: Mapping[str, Any], num_joints: Optional[int] = None, num_classes: Optional[int] = None) -> None:
    """Raise one :class:`~flowkit_motion.method.schema.ConfigError` listing every problem of ``cfg``.

    Args:
        cfg: a resolved config.
        num_joints, num_classes: the data's, when known.

    Raises:
        ConfigError: ``config has N problem(s): ...`` (each naming its key).
    """
    found = problems(cfg, num_joints, num_classes)
    if found:
        noun = "problem" if len(found) == 1 else "problems"
        raise ConfigError(f"config has {len(found)} {noun}: " + "; ".join(found))


__all__ = ["OPEN_TARGETS", "preflight", "problems", "validate"]
