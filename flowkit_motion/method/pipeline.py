"""A trained run as one object: load it, sample motions, decode, save.

::

    import flowkit_motion
    pipe = flowkit_motion.load("runs/dsdfm")
    motions = pipe.sample(16, label="run")      # MotionSamples: positions, labels, skeleton

A run folder is written by :func:`flowkit_motion.method.train.train_run`; its files are
described (and read) by :mod:`flowkit_motion.method.rundir`.
"""

from __future__ import annotations

import difflib
import os
import warnings
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence, Union

import numpy as np
import torch
from torch import nn

from flowkit.devices import resolve_device
from flowkit.guidance import GuidedModel, check_guidance_scale
from flowkit_motion.data import MotionSamples, get_skeleton, save_samples
from flowkit_motion.method import rundir
from flowkit_motion.method.bvh_files import write_bvh_files
from flowkit_motion.method.latents import LatentStats, extract_latents
from flowkit_motion.method.stage2 import build_model, cond_factors, sample_latents, sampler_for

LabelArg = Union[None, int, str, Sequence[Union[int, str]], np.ndarray, torch.Tensor]


class MotionPipeline:
    """Stage-1 decoder + stage-2 flow of one run, ready to sample.

    Attributes:
        run_dir: the run folder.
        config: resolved config (dict) the run was trained with.
        label_names: action names (index = label).
        style_names: style names (empty when the dataset has none).
        factors: the condition factors of ``data.cond``: ``()``, ``("action",)``,
            ``("style",)`` or ``("action", "style")``.
        conditional: True when the run was trained with a condition (``data.cond != "none"``).
        num_classes: the drift's class count(s) (int, tuple or None).
        skeleton: :class:`flowkit_motion.data.Skeleton` of the motions.
        fps: frame rate of the motions.
        vqvae, model: the stage-1 VQ-VAE and the stage-2 EMA network (eval mode).
        stats: :class:`flowkit_motion.method.latents.LatentStats` normalising the latents.
    """

    def __init__(
        self,
        run_dir: Path,
        config: dict[str, Any],
        meta: dict[str, Any],
        vqvae: nn.Module,
        model: nn.Module,
        stats: LatentStats,
        device: torch.device,
        num_classes: Any = None,
    ) -> None:
        self.run_dir = Path(run_dir)
        self.config = config
        self.meta = meta
        self.vqvae = vqvae
        self.model = model
        self.stats = stats
        self.device = device
        self.label_names: list[str] = list(meta["label_names"])
        self.style_names: list[str] = list(meta.get("style_names", []))
        self.factors = cond_factors(config)
        self.conditional = bool(self.factors)
        self.num_classes = num_classes
        self.model_card: Optional[dict[str, Any]] = None  # set for pretrained models
        self.skeleton = get_skeleton(meta["skeleton"])
        self.fps = float(meta["fps"])
        self.latent_shape = tuple(meta["latent_shape"])
        self.num_joints = int(meta["num_joints"])
        self.window = int(config["data"]["window"])

    def __repr__(self) -> str:
        s2 = self.config["stage2"]
        return (
            f"MotionPipeline({self.run_dir}, method={self.config['method']['name']!r}, "
            f"cond={self.config['data']['cond']!r}, sampler={s2['sampler']['name']!r}, "
            f"latent={tuple(self.latent_shape)})"
        )

    # -- labels ------------------------------------------------------------------------
    def label_index(self, label: Union[int, str]) -> int:
        """Index of one action given by name or index.

        Raises:
            ValueError: unknown name or index out of range (lists the valid actions).
        """
        return _name_index(label, self.label_names, "label", "action")

    def style_index(self, style: Union[int, str]) -> int:
        """Index of one style given by name or index.

        Raises:
            ValueError: unknown name or index out of range (lists the valid styles).
        """
        return _name_index(style, self.style_names, "style", "style")

    def labels_for(self, n: int, label: LabelArg = None, style: LabelArg = None) -> Optional[torch.Tensor]:
        """The per-sample condition for a request, or None for an unconditional run.

        Returns (n,) action (or style) indices for a one-factor run and (n, 2) rows
        (action, style) for an ``action+style`` run. A factor left as None is spread
        evenly (in order, cycling; with both None every (action, style) pair in turn),
        so an evaluation covers every class.

        Raises:
            ValueError: a label or style the run was not trained with (valid values listed).
        """
        cond = self.config["data"]["cond"]
        if label is not None and not self.factors:
            raise ValueError(
                f"label: run {self.run_dir} was trained unconditionally (data.cond = 'none'); sample it with label=None"
            )
        if label is not None and "action" not in self.factors:
            raise ValueError(
                f"label: run {self.run_dir} was trained without action labels (data.cond = {cond!r}); "
                "sample it with label=None"
            )
        if style is not None and "style" not in self.factors:
            valid = "none (sample it with style=None)"
            raise ValueError(
                f"style: run {self.run_dir} was trained without styles (data.cond = {cond!r}); valid styles: {valid}"
            )
        if not self.factors:
            return None
        cols = []
        spread = 1
        for factor in self.factors:
            names, value = (self.label_names, label) if factor == "action" else (self.style_names, style)
            if value is None:
                cols.append((torch.arange(n) // spread) % len(names))
                spread *= len(names)
                continue
            index = self.label_index if factor == "action" else self.style_index
            if isinstance(value, (str, int, np.integer)) and not isinstance(value, bool):
                cols.append(torch.full((n,), index(value), dtype=torch.long))
                continue
            items = value.tolist() if isinstance(value, (np.ndarray, torch.Tensor)) else list(value)
            if len(items) != n:
                arg = "label" if factor == "action" else "style"
                raise ValueError(f"{arg}: got {len(items)} {arg}s for n={n} samples")
            cols.append(torch.tensor([index(v) for v in items], dtype=torch.long))
        return cols[0] if len(cols) == 1 else torch.stack(cols, dim=1)

    def split_condition(self, cond: Optional[torch.Tensor], n: int) -> tuple[np.ndarray, np.ndarray]:
        """(actions (n,), styles (n,)) int64 of a condition from :meth:`labels_for`; -1 = none."""
        actions, styles = np.full(n, -1, dtype=np.int64), np.full(n, -1, dtype=np.int64)
        if cond is not None:
            cols = cond.reshape(n, -1).numpy().astype(np.int64)
            for k, factor in enumerate(self.factors):
                (actions if factor == "action" else styles)[:] = cols[:, k]
        return actions, styles

    def guided_model(self, guidance: Optional[float]) -> nn.Module:
        """The stage-2 network with classifier-free guidance ``w``.

        ``None`` takes the run's ``stage2.guidance`` (1 when the config has none); ``w = 1``
        is the network itself.

        Raises:
            ValueError: a non-finite or negative scale, or guidance on an unconditional run.
        """
        if guidance is None:
            guidance = self.config["stage2"].get("guidance", 1.0)
            if guidance == 1.0:
                return self.model

        w = check_guidance_scale(guidance)
        if not self.conditional:
            raise ValueError(
                f"guidance: run {self.run_dir} is unconditional (data.cond = 'none'); "
                "guidance needs a conditional run (valid: omit it)"
            )
        if self.config["stage2"].get("cond_dropout", 0.0) <= 0 and w != 1.0:
            warnings.warn(
                f"run {self.run_dir} was trained without stage2.cond_dropout: its null class is "
                "untrained, so guidance mixes in an untrained output",
                stacklevel=3,
            )
        return GuidedModel(self.model, w, self.num_classes)

    # -- latents <-> motions -------------------------------------------------------------
    def check_motions(self, x: Any, name: str = "motions") -> torch.Tensor:
        """Require (N, window, J, 3) motions matching this run's skeleton."""
        x = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x, dtype=torch.float32)
        if x.dim() != 4 or x.shape[-1] != 3:
            raise ValueError(f"{name} must have shape (N, T, J, 3), got {tuple(x.shape)}")
        if x.shape[2] != self.num_joints:
            raise ValueError(
                f"{name} have {x.shape[2]} joints but run {self.run_dir} was trained on {self.num_joints} "
                f"({self.skeleton.name})"
            )
        if x.shape[1] != self.window:
            raise ValueError(f"{name} have {x.shape[1]} frames but the run's window is {self.window}")
        return x

    @torch.no_grad()
    def encode(self, x: Any) -> torch.Tensor:
        """Motions (N, window, J, 3) -> normalised latents (N, L, D), as stage 2 saw them."""
        x = self.check_motions(x)
        z = extract_latents(self.vqvae, x, self.config["stage2"]["latent"])
        return self.stats.normalize(z)

    @torch.no_grad()
    def decode(self, z: torch.Tensor, snap: Optional[bool] = None, batch_size: int = 512) -> np.ndarray:
        """Normalised latents (N, L, D) -> motions (N, window, J, 3) in metres.

        Args:
            z: latents in the flow's normalised space.
            snap: quantise to the nearest codebook vectors before decoding (default: the
                run's ``stage2.snap_to_codebook``).
        """
        return self.decode_body(z, snap=snap, batch_size=batch_size)[0]

    @torch.no_grad()
    def decode_body(
        self, z: torch.Tensor, snap: Optional[bool] = None, batch_size: int = 512
    ) -> tuple[np.ndarray, Optional[np.ndarray]]:
        """As :meth:`decode`, also returning the decoder's local joint rotations (N, window, J, 3, 3)
        when its output is a body (VQ-VAE ``output="body"``), else None."""
        snap = self.config["stage2"]["snap_to_codebook"] if snap is None else snap
        out, rots = [], []
        for s in range(0, z.shape[0], batch_size):
            zz = self.stats.denormalize(z[s : s + batch_size].to(self.device))
            if snap:
                zz = self.vqvae.quantize(zz)[0]
            body = self.vqvae.decode_body(zz)
            out.append(body.positions.float().cpu())
            if body.rotations is not None:
                rots.append(body.rotations.float().cpu())
        return torch.cat(out).numpy(), (torch.cat(rots).numpy() if rots else None)

    @torch.no_grad()
    def reconstruct(self, x: Any, snap: Optional[bool] = None, batch_size: int = 512) -> np.ndarray:
        """Stage 1 alone: ``decode(encode(x))`` of real motions (N, window, J, 3), in metres.

        The latent is the one stage 2 models (``stage2.latent``); with ``snap`` (default:
        the run's ``stage2.snap_to_codebook``) it is quantised before decoding, as a
        generated latent would be. The evaluation's ``Reconstruction`` row.
        """
        return self.decode(self.encode(x), snap=snap, batch_size=batch_size)

    def describe_reconstruction(self, snap: Optional[bool] = None) -> str:
        """One line saying what :meth:`reconstruct` does for this run."""
        s2 = self.config["stage2"]
        snap = s2["snap_to_codebook"] if snap is None else snap
        return (
            f"the run's VQ-VAE, decode(encode(x)) on latent {s2['latent']!r}, "
            f"{'snapped to the codebook' if snap else 'not snapped to the codebook'} (snap={str(bool(snap)).lower()})"
        )

    def sample_latents(
        self,
        n: int,
        label: LabelArg = None,
        sampler: Optional[Mapping[str, Any]] = None,
        seed: Optional[int] = 0,
        generator: Optional[torch.Generator] = None,
        batch_size: int = 512,
        progress: bool = False,
        style: LabelArg = None,
        guidance: Optional[float] = None,
    ) -> tuple[torch.Tensor, Optional[torch.Tensor], int]:
        """Normalised latents (n, L, D), their condition (or None) and the model evaluations used.

        The noise z1 is the first thing drawn from the seeded generator, so two samplers
        called with the same seed start from the same z1 (e.g. DivSDE vs DerODE alone,
        ``sampler={"name": "euler", "steps": 1}``: their difference is what DivSDE adds).
        """
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        labels = self.labels_for(n, label, style)
        model = self.guided_model(guidance)
        built, _ = sampler_for(self.config, sampler)
        if generator is None and seed is not None:
            generator = torch.Generator().manual_seed(int(seed))
        z, nfe = sample_latents(
            model,
            built,
            n,
            self.latent_shape,
            labels,
            generator=generator,
            batch_size=batch_size,
            device=self.device,
            progress=progress,
        )
        return z, labels, nfe

    def sample(
        self,
        n: int,
        label: LabelArg = None,
        *,
        sampler: Optional[Mapping[str, Any]] = None,
        seed: Optional[int] = 0,
        generator: Optional[torch.Generator] = None,
        batch_size: int = 512,
        progress: bool = False,
        snap: Optional[bool] = None,
        style: LabelArg = None,
        guidance: Optional[float] = None,
    ) -> Any:
        """Generate ``n`` motions.

        Args:
            n: number of motions.
            label: action name or index for all samples, a sequence of per-sample
                labels, or None (conditional runs: every action equally often).
            sampler: sampler override, e.g. ``{"name": "euler", "steps": 1}`` or
                ``{"eta": 0.5}`` (options merged into the run's sampler when no new name).
            seed: seed of the noise (ignored when ``generator`` is given; None = global RNG).
            generator: a torch.Generator for the noise.
            batch_size: samples per sampler call.
            progress: tqdm bar over batches.
            snap: quantise the generated latents to the VQ-VAE codebook before decoding
                (None: the run's ``stage2.snap_to_codebook``).
            style: style name or index, a sequence of them, or None (runs trained with
                ``data.cond = "action+style"`` or ``"style"``; None: every style in turn).
            guidance: classifier-free guidance scale w >= 0 (None: the run's
                ``stage2.guidance``, 1 = plain conditional sampling when the config sets
                none; w > 1 strengthens the condition, 0 ignores it). The null row
                drops every factor, so guidance is with respect to action and style
                together.

        Returns:
            :class:`flowkit_motion.data.MotionSamples` with positions (n, window, J, 3),
            labels (n,) (-1 where the run has no actions), styles (n,) (-1 where none),
            label and style names, skeleton and fps.

        Raises:
            ValueError: unknown label or style (valid ones listed), a label / style / guidance
                the run was not trained for, a bad guidance scale, or a sampler that does
                not fit the objective.

        Example:
            >>> pipe = load("runs/dsdfm")               # doctest: +SKIP
            >>> pipe.sample(4, label="run").positions.shape  # doctest: +SKIP
            (4, 60, 21, 3)
        """
        z, labels, nfe = self.sample_latents(
            n, label, sampler, seed, generator, batch_size, progress, style=style, guidance=guidance
        )
        positions, rotations = self.decode_body(z, snap=snap, batch_size=batch_size)
        ys, styles = self.split_condition(labels, n)
        self.last_nfe = nfe
        with_styles = "style" in self.factors
        return MotionSamples(
            positions=positions,
            labels=ys,
            label_names=list(self.label_names),
            skeleton=self.skeleton,
            fps=self.fps,
            styles=styles if with_styles else None,
            style_names=list(self.style_names) if with_styles else [],
            rotations=rotations,
            rest_offsets=None if rotations is None else self.vqvae.rest_offsets.cpu().numpy(),
        )

    # -- output ------------------------------------------------------------------------------
    def save(self, samples: Any, path: Union[str, os.PathLike]) -> Path:
        """Write samples as a sample file (:func:`flowkit_motion.data.save_samples`)."""
        return save_samples(
            path,
            samples.positions,
            samples.labels,
            samples.label_names,
            samples.skeleton,
            samples.fps,
            styles=samples.styles,
            style_names=samples.style_names,
            rotations=getattr(samples, "rotations", None),
            rest_offsets=getattr(samples, "rest_offsets", None),
        )

    def write_bvh(self, samples: Any, folder: Union[str, os.PathLike], overwrite: bool = False) -> list[Path]:
        """One BVH file per motion, named ``<index>_<label>.bvh`` (:func:`write_bvh_files`)."""
        return write_bvh_files(samples, folder, overwrite=overwrite)

    def num_parameters(self) -> dict[str, int]:
        """Parameter counts: ``stage1`` (VQ-VAE incl. codebook), ``stage2`` (drift), ``total``."""
        s1 = int(self.vqvae.num_parameters()["total"])
        s2 = sum(p.numel() for p in self.model.parameters())
        return {"stage1": s1, "stage2": s2, "total": s1 + s2}

    def describe_sampler(self, overrides: Optional[Mapping[str, Any]] = None) -> str:
        _, section = sampler_for(self.config, overrides)
        opts = ", ".join(f"{k}={v}" for k, v in section.items() if k != "name")
        return f"{section['name']}({opts})"


def _name_index(value: Union[int, str], names: list[str], arg: str, what: str) -> int:
    """Index of ``value`` (a name or an index) in ``names``; ValueError naming ``arg`` and the valid values."""
    valid = ", ".join(f"{i}={n}" for i, n in enumerate(names))
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{arg} must be a {what} name or index, got {value!r}; valid: {valid}")
    if isinstance(value, (int, np.integer)):
        if not 0 <= int(value) < len(names):
            raise ValueError(f"{arg} index {int(value)} is out of range; valid: {valid}")
        return int(value)
    if isinstance(value, str):
        if value in names:
            return names.index(value)

        close = difflib.get_close_matches(value, names, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"unknown {arg} {value!r}{hint}; valid {arg}s: {', '.join(names)}")
    raise ValueError(f"{arg} must be a {what} name or index, got {type(value).__name__}; valid: {valid}")


def load(run_dir: Union[str, os.PathLike], device: Optional[Union[str, torch.device]] = None) -> MotionPipeline:
    """Load a trained run folder for sampling.

    Args:
        run_dir: folder written by ``flowkit-motion train`` (or :func:`flowkit_motion.method.train.train_run`).
        device: "cpu", "cuda", "auto" or None (cuda when available); see
            :func:`flowkit.devices.resolve_device`.

    Returns:
        A :class:`MotionPipeline`.

    Raises:
        FileNotFoundError: the folder, its config or a checkpoint is missing (named).
        ValueError: the run is incomplete or its files disagree, or an unknown / unavailable device.

    Example:
        >>> import flowkit_motion                          # doctest: +SKIP
        >>> pipe = flowkit_motion.load("runs/dsdfm")       # doctest: +SKIP
        >>> pipe.sample(16, label="run")                   # doctest: +SKIP
    """
    run_dir = Path(run_dir)
    dev = resolve_device(device)
    config = rundir.read_run_config(run_dir)
    meta = rundir.read_meta(run_dir)
    rundir.verify_checksum(run_dir, meta, rundir.STAGE1_FILE, "stage-1 checkpoint")
    vqvae = rundir.load_stage1(run_dir, dev)
    rundir.verify_checksum(run_dir, meta, rundir.STAGE2_FILE, "stage-2 checkpoint")
    state = rundir.load_stage2(run_dir)
    latent_shape = tuple(state["latent_shape"])
    if tuple(meta["latent_shape"]) != latent_shape:
        raise ValueError(f"run {run_dir}: meta.json latent shape {meta['latent_shape']} != checkpoint {latent_shape}")
    num_classes = state["num_classes"]
    model = build_model(config, latent_shape, num_classes)
    model.load_state_dict(state["state_dict"])
    model.to(dev).eval()
    stats = LatentStats.from_state_dict(state["stats"])
    num_classes = tuple(num_classes) if isinstance(num_classes, (list, tuple)) else num_classes
    return MotionPipeline(run_dir, config, meta, vqvae, model, stats, dev, num_classes=num_classes)


__all__ = ["MotionPipeline", "load"]
