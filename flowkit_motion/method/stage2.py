"""Stage 2 of DSDFM and its baselines: latents from the trained VQ-VAE, then a flow on them.

Everything here is generic: the coupler, drift, objective and sampler are built by name
from the ``[stage2.*]`` sections of a resolved config (see :mod:`flowkit_motion.method.config`),
so DSDFM, VPSDE, VESDE, flow matching and OT-without-consistency run through the same
functions.

The latents it trains on (and their normalisation) come from
:mod:`flowkit_motion.method.latents`.

Example:
    >>> # given a trained vqvae and windows x (N, 60, J, 3):
    >>> # z = extract_latents(vqvae, x); stats = LatentStats.fit(z, "channel")
    >>> # drift, result = train_stage2(cfg, stats.normalize(z), labels, run_dir)
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

import flowkit.drifts
from flowkit.fit import build_sampler, check_fit
from flowkit.guidance import CondDropout
from flowkit.train import TrainConfig, Trainer
from flowkit_motion.method.latents import (  # noqa: F401  (re-exported: their home was this module)
    LatentStats,
    extract_latents,
    max_pairwise_distance,
    resolve_auto_options,
    training_styles,
    training_windows,
)
from flowkit_motion.method.schema import ConfigError, registry_options


# -- building the parts ----------------------------------------------------------------
def build_drift(cfg: Mapping[str, Any], latent_shape: tuple[int, int], num_classes: Any) -> nn.Module:
    """The ``[stage2.drift]`` network for latents of shape (L, D), class-conditioned if ``num_classes``."""
    section = cfg["stage2"]["drift"]
    opts = registry_options(section)
    length, dim = latent_shape
    if section["name"] == "mlp":  # vectors: the pipeline flattens (L, D) for it
        opts.update(dim=length * dim)
    else:
        opts.update(dim=dim, seq_len=length)
    opts["num_classes"] = num_classes
    return flowkit.drifts.build(section["name"], **opts)


class FlatDrift(nn.Module):
    """Wrap a vector drift (B, L*D) so that it takes and returns (B, L, D) latents."""

    def __init__(self, net: nn.Module, latent_shape: tuple[int, int]) -> None:
        super().__init__()
        self.net = net
        self.latent_shape = tuple(latent_shape)

    def forward(self, z: torch.Tensor, t: torch.Tensor, cond: Optional[torch.Tensor] = None) -> torch.Tensor:
        return self.net(z.reshape(z.shape[0], -1), t, cond).reshape(z.shape)


def build_model(cfg: Mapping[str, Any], latent_shape: tuple[int, int], num_classes: Any) -> nn.Module:
    """:func:`build_drift`, wrapped by :class:`FlatDrift` when the drift works on vectors."""
    net = build_drift(cfg, latent_shape, num_classes)
    return FlatDrift(net, latent_shape) if cfg["stage2"]["drift"]["name"] == "mlp" else net


def build_part(cfg: Mapping[str, Any], what: str, **extra: Any) -> Any:
    """Build ``stage2.<what>`` (coupler / objective / sampler) from its registry.

    A sampler is built for the config's objective (:func:`flowkit.fit.build_sampler`): a
    score sampler integrates the objective's own SDE, not a copy of its parameters.
    """
    group = {"coupler": "couplers", "objective": "objectives", "sampler": "samplers"}[what]
    reg = importlib.import_module(f"flowkit.{group}")
    section = cfg["stage2"][what]
    opts = {**registry_options(section), **extra}
    bad = [k for k, v in opts.items() if v == "auto"]
    if bad:
        raise ConfigError(f"stage2.{what}.{bad[0]} = 'auto' must be resolved from the latents first (train the run)")
    try:
        if what == "sampler":
            return build_sampler(section["name"], build_part(cfg, "objective"), **opts)
        return reg.build(section["name"], **opts)
    except TypeError as exc:
        raise ConfigError(f"[stage2.{what}] {exc}") from exc


COND_FACTORS = {"none": (), "action": ("action",), "style": ("style",), "action+style": ("action", "style")}


def cond_factors(cfg: Mapping[str, Any]) -> tuple[str, ...]:
    """The categorical factors the drift is conditioned on, in ``cond`` column order."""
    return COND_FACTORS[cfg["data"]["cond"]]


def num_classes_for(
    cfg: Mapping[str, Any], label_names: list[str], style_names: Optional[list[str]] = None
) -> Optional[int | tuple[int, ...]]:
    """Class count(s) of the drift for ``data.cond``.

    One factor gives an int (``cond`` (B,); the layout of every earlier run), two give a
    tuple ``(actions, styles)`` (``cond`` (B, 2)); ``"none"`` gives None.

    Raises:
        ValueError: styles are asked for but the dataset has none.
    """
    factors = cond_factors(cfg)
    if "style" in factors and not style_names:
        raise ValueError(
            f"data.cond = {cfg['data']['cond']!r} needs style labels, but dataset "
            f"{cfg['data']['name']!r} has none (use data.cond = 'action' or 'none')"
        )
    counts = [len(label_names) if f == "action" else len(style_names or []) for f in factors]
    if not counts:
        return None
    return counts[0] if len(counts) == 1 else tuple(counts)


def condition_labels(cfg: Mapping[str, Any], actions: Any, styles: Any = None) -> Optional[torch.Tensor]:
    """The ``cond`` tensor for ``data.cond``: (N,) for one factor, (N, 2) for action+style, or None.

    Raises:
        ValueError: a factor's labels are missing, or some are -1 (no label).

    Example:
        >>> cfg = {"data": {"cond": "action+style", "name": "x"}}
        >>> condition_labels(cfg, [0, 2], [1, 1]).tolist()
        [[0, 1], [2, 1]]
    """
    factors = cond_factors(cfg)
    if not factors:
        return None
    cols = {"action": actions, "style": styles}
    if any(cols[f] is None for f in factors):
        raise ValueError(f"data.cond = {cfg['data']['cond']!r} needs {' and '.join(factors)} labels")
    parts = [torch.as_tensor(np.asarray(cols[f]), dtype=torch.long) for f in factors]
    for factor, part in zip(factors, parts):
        if part.numel() and int(part.min()) < 0:  # -1 = "none": the drift has no class for it
            missing = int((part < 0).sum())
            raise ValueError(
                f"data.cond = {cfg['data']['cond']!r} needs a {factor} for every clip, but {missing} of "
                f"{part.numel()} have none (label them, or use a data.cond without {factor!r})"
            )
    return parts[0] if len(parts) == 1 else torch.stack(parts, dim=1)


def cond_dropout(cfg: Mapping[str, Any]) -> float:
    """``stage2.cond_dropout`` of a conditional run (0 for unconditional runs and runs written before the key)."""
    if not cond_factors(cfg):
        return 0.0
    return float(cfg["stage2"].get("cond_dropout", 0.0))


# -- training --------------------------------------------------------------------------------
def train_config(cfg: Mapping[str, Any], progress: Optional[bool] = None, device: Optional[str] = None) -> Any:
    """The :class:`flowkit.train.TrainConfig` of ``[stage2.train]``."""
    opts = dict(cfg["stage2"]["train"])
    if progress is not None:
        opts["progress"] = progress
    if device is not None:
        opts["device"] = device
    try:
        return TrainConfig.from_dict(opts, source="[stage2.train]")
    except TypeError as exc:
        raise ConfigError(str(exc)) from exc


def train_stage2(
    cfg: Mapping[str, Any],
    z: torch.Tensor,
    labels: Optional[torch.Tensor],
    num_classes: Any,
    run_dir: Optional[str | Path] = None,
    progress: Optional[bool] = None,
    device: Optional[str] = None,
    resume: bool = False,
    resume_command: Optional[str] = None,
    hooks: Sequence[Any] = (),
) -> tuple[nn.Module, Any]:
    """Train the stage-2 drift (or score) network on normalised latents.

    Args:
        cfg: resolved config (``"auto"`` options already resolved).
        z: normalised training latents (N, L, D).
        labels: the condition of every latent (:func:`condition_labels`: (N,) or (N, K)),
            used for label-aware coupling and the class-conditioned drift when
            ``data.cond`` is not ``"none"``; ignored otherwise.
        num_classes: the drift's class count(s) (:func:`num_classes_for`), or None.
        run_dir: folder for the trainer's checkpoints and logs.
        progress: tqdm bar (None: only on a terminal).
        device: "cpu" / "cuda" / "auto" override of ``stage2.train.device``.
        resume: continue from the newest valid checkpoint in ``run_dir``.
        resume_command: the command printed after SIGINT/SIGTERM.
        hooks: trainer hooks (``hook(trainer)`` after every step, off the training clock),
            e.g. :class:`flowkit.train.hooks.EMASnapshots`.

    Returns:
        ``(ema_model, train_result)``: the EMA network (the one sampled from) and the
        trainer's result.
    """
    if z.dim() != 3 or z.shape[0] == 0:
        raise ValueError(f"stage-2 latents must be a non-empty (N, L, D) tensor, got {tuple(z.shape)}")
    conditional = bool(cond_factors(cfg))
    if conditional and labels is None:
        raise ValueError(f"data.cond = {cfg['data']['cond']!r} needs labels for the latents")
    tcfg = train_config(cfg, progress, device)
    # the initial weights depend on the config's seed only, not on what ran before in this
    # process (stage 1 trained or skipped on resume), so a resumed run starts identically
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(tcfg.seed)
        model = build_model(cfg, (z.shape[1], z.shape[2]), num_classes if conditional else None)
    objective = build_part(cfg, "objective")
    p_drop = cond_dropout(cfg)
    if p_drop > 0:
        # the null class is trained here, so guidance and "no style" sampling have a target
        objective = CondDropout(objective, p_drop, num_classes)
    coupler = build_part(cfg, "coupler")
    # plain tensors: the trainer indexes them directly (and can ship them to its
    # coupling worker processes cheaply)
    data = (z.float().contiguous(), labels.long().contiguous()) if conditional else z.float().contiguous()
    trainer = Trainer(
        model,
        objective,
        data,
        config=tcfg,
        coupler=coupler,
        run_dir=run_dir,
        resume_command=resume_command,
        hooks=hooks,
        stage="stage 2",
    )
    result = trainer.fit(resume=resume)
    return trainer.ema_model, result


# -- sampling ---------------------------------------------------------------------------------
def check_compatible(cfg: Mapping[str, Any], sampler: Optional[str] = None) -> None:
    """Refuse an objective/sampler pair that cannot work together (both named in the message).

    Decided by what each declares (:func:`flowkit.fit.check_fit`): score objectives
    (``dsm_vp``, ``dsm_ve``) learn a score that only the reverse SDE of the same family
    integrates; a drift objective's velocity is what every other sampler integrates.

    Raises:
        ConfigError: the pair does not fit (lists the samplers that do).
    """
    objective = cfg["stage2"]["objective"]["name"]
    sampler = sampler or cfg["stage2"]["sampler"]["name"]
    try:
        check_fit(objective, sampler)
    except ValueError as exc:
        raise ConfigError(f"incompatible config: {exc}") from exc


def sampler_for(cfg: Mapping[str, Any], overrides: Optional[Mapping[str, Any]] = None) -> Any:
    """Build the sampler of ``cfg`` or, with ``overrides`` holding ``name``, another one.

    Returns:
        ``(sampler, section)``: the sampler, built for the config's objective (so a reverse
        SDE is the trained one), and its resolved ``[stage2.sampler]`` section.
    """
    section = dict(cfg["stage2"]["sampler"])
    if overrides:
        if "name" in overrides and overrides["name"] != section["name"]:
            section = {"name": overrides["name"]}
        section.update({k: v for k, v in overrides.items() if v is not None})
    check_compatible(cfg, section["name"])
    return build_part({"stage2": {"sampler": section, "objective": cfg["stage2"]["objective"]}}, "sampler"), section


@torch.no_grad()
def sample_latents(
    model: nn.Module,
    sampler: Any,
    n: int,
    latent_shape: tuple[int, int],
    labels: Optional[torch.Tensor],
    generator: Optional[torch.Generator] = None,
    batch_size: int = 512,
    device: Optional[torch.device] = None,
    progress: bool = False,
) -> tuple[torch.Tensor, int]:
    """Draw ``n`` normalised latents: noise z1 ~ N(0, I) at t = 1 integrated to t = 0.

    Returns:
        ``(latents (n, L, D) on CPU, total model evaluations)``.
    """
    device = device or next(model.parameters()).device
    outs, nfe = [], 0
    starts = range(0, n, batch_size)
    if progress:
        starts = tqdm(starts, desc="sample", unit="batch", leave=False)
    # all noise first: the same seed gives the same z1 whatever the sampler draws later
    noise = torch.randn((n, *latent_shape), generator=generator)
    for s in starts:
        b = min(batch_size, n - s)
        z1 = noise[s : s + b].to(device)
        cond = None if labels is None else labels[s : s + b].to(device)
        result = sampler.run(model, z1, cond=cond, generator=generator)
        outs.append(result.samples.float().cpu())
        nfe += result.nfe
    return torch.cat(outs), nfe


__all__ = [
    "COND_FACTORS",
    "FlatDrift",
    "LatentStats",
    "build_drift",
    "build_model",
    "build_part",
    "cond_dropout",
    "cond_factors",
    "condition_labels",
    "extract_latents",
    "max_pairwise_distance",
    "num_classes_for",
    "resolve_auto_options",
    "sample_latents",
    "sampler_for",
    "training_styles",
    "train_config",
    "train_stage2",
    "training_windows",
]
