"""Check a whole resolved config before anything trains or is written.

``config.validate`` checks key names and types; this module checks the *values* the way
the parts themselves would, by building them: the VQ-VAE on the ``meta`` device (shapes
without memory or time), both stages' :class:`flowkit.train.TrainConfig`, the stage-2
drift (again on ``meta``), objective, coupler and sampler through their factories. Every
problem is collected and reported at once, each naming its key.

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
from typing import Any, Mapping, Optional

import torch

from flowkit_motion.method.config import ConfigError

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
    from flowkit_motion.method.stage2 import build_model, build_part, cond_factors, sampler_for, train_config
    from flowkit_motion.method.train import stage1_arguments
    from flowkit_motion.vqvae.presets import build_vqvae, get_preset
    from flowkit_motion.vqvae.train import preset_train_config

    found: list[str] = []
    s1, s2, data = cfg["stage1"], cfg["stage2"], cfg["data"]
    latent_shape: Optional[tuple[int, int]] = None
    try:
        prof = get_preset(s1["preset"])
    except (ValueError, KeyError) as exc:
        found.append(f"stage1.preset: {_message(exc)}")
        prof = None
    if prof is not None:
        try:
            with torch.device("meta"):
                vq = build_vqvae(
                    s1["preset"],
                    num_joints=num_joints or _PLACEHOLDER_JOINTS,
                    frames=data["window"],
                    **s1.get("model", {}),
                )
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
    """Raise one :class:`~flowkit_motion.method.config.ConfigError` listing every problem of ``cfg``.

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


__all__ = ["preflight", "problems"]
