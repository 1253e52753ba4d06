"""A trained run as one object: load it, sample motions, decode, save.

::

    import flowkit_motion
    pipe = flowkit_motion.load("runs/dsdfm")
    motions = pipe.sample(16, label="run")      # MotionSamples: positions, labels, skeleton

A run folder is written by :func:`flowkit_motion.method.train.train_run`; its files are
described (and read) by :mod:`flowkit_motion.method.rundir`.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence, Union

import numpy as np
import torch
from torch import nn

from flowkit.devices import resolve_device
from flowkit_motion.method import rundir
from flowkit_motion.method.latents import LatentStats, extract_latents
from flowkit_motion.method.stage2 import build_model, sample_latents, sampler_for

LabelArg = Union[None, int, str, Sequence[Union[int, str]], np.ndarray, torch.Tensor]


class MotionPipeline:
    """Stage-1 decoder + stage-2 flow of one run, ready to sample.

    Attributes:
        run_dir: the run folder.
        config: resolved config (dict) the run was trained with.
        label_names: action names (index = label).
        conditional: True when the run was trained with ``data.cond = "action"``.
        skeleton: :class:`flowkit_motion.data.Skeleton` of the motions.
        fps: frame rate of the motions.
        vqvae, model: the stage-1 VQ-VAE and the stage-2 EMA network (eval mode).
        stats: :class:`flowkit_motion.method.latents.LatentStats` normalising the latents.
    """

    def __init__(self, run_dir: Path, config: dict[str, Any], meta: dict[str, Any], vqvae: nn.Module,
                 model: nn.Module, stats: LatentStats, device: torch.device) -> None:
        from flowkit_motion.data import get_skeleton

        self.run_dir = Path(run_dir)
        self.config = config
        self.meta = meta
        self.vqvae = vqvae
        self.model = model
        self.stats = stats
        self.device = device
        self.label_names: list[str] = list(meta["label_names"])
        self.conditional = config["data"]["cond"] == "action"
        self.skeleton = get_skeleton(meta["skeleton"])
        self.fps = float(meta["fps"])
        self.latent_shape = tuple(meta["latent_shape"])
        self.num_joints = int(meta["num_joints"])
        self.window = int(config["data"]["window"])

    def __repr__(self) -> str:
        s2 = self.config["stage2"]
        return (f"MotionPipeline({self.run_dir}, method={self.config['method']['name']!r}, "
                f"cond={self.config['data']['cond']!r}, sampler={s2['sampler']['name']!r}, "
                f"latent={tuple(self.latent_shape)})")

    # -- labels ------------------------------------------------------------------------
    def label_index(self, label: Union[int, str]) -> int:
        """Index of one action given by name or index.

        Raises:
            ValueError: unknown name or index out of range (lists the valid actions).
        """
        valid = ", ".join(f"{i}={n}" for i, n in enumerate(self.label_names))
        if isinstance(label, (bool, np.bool_)):
            raise ValueError(f"label must be an action name or index, got {label!r}; valid: {valid}")
        if isinstance(label, (int, np.integer)):
            if not 0 <= int(label) < len(self.label_names):
                raise ValueError(f"label index {int(label)} is out of range; valid: {valid}")
            return int(label)
        if isinstance(label, str):
            if label in self.label_names:
                return self.label_names.index(label)
            import difflib

            close = difflib.get_close_matches(label, self.label_names, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"unknown label {label!r}{hint}; valid labels: {', '.join(self.label_names)}")
        raise ValueError(f"label must be an action name or index, got {type(label).__name__}; valid: {valid}")

    def labels_for(self, n: int, label: LabelArg = None) -> Optional[torch.Tensor]:
        """Per-sample labels (n,) for a request, or None for an unconditional run.

        ``label=None`` on a conditional run gives every action equally often (in order,
        cycling), because the drift was trained with labels only (its null class is untrained).
        """
        if not self.conditional:
            if label is not None:
                raise ValueError(
                    f"run {self.run_dir} was trained unconditionally (data.cond = 'none'); sample it with label=None"
                )
            return None
        if label is None:
            return torch.arange(n) % len(self.label_names)
        if isinstance(label, (str, int, np.integer)) and not isinstance(label, bool):
            return torch.full((n,), self.label_index(label), dtype=torch.long)
        items = label.tolist() if isinstance(label, (np.ndarray, torch.Tensor)) else list(label)
        if len(items) != n:
            raise ValueError(f"label: got {len(items)} labels for n={n} samples")
        return torch.tensor([self.label_index(v) for v in items], dtype=torch.long)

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
        snap = self.config["stage2"]["snap_to_codebook"] if snap is None else snap
        out = []
        for s in range(0, z.shape[0], batch_size):
            zz = self.stats.denormalize(z[s : s + batch_size].to(self.device))
            if snap:
                zz = self.vqvae.quantize(zz)[0]
            out.append(self.vqvae.decode(zz).float().cpu())
        return torch.cat(out).numpy()

    def sample_latents(
        self,
        n: int,
        label: LabelArg = None,
        sampler: Optional[Mapping[str, Any]] = None,
        seed: Optional[int] = 0,
        generator: Optional[torch.Generator] = None,
        batch_size: int = 512,
        progress: bool = False,
    ) -> tuple[torch.Tensor, Optional[torch.Tensor], int]:
        """Normalised latents (n, L, D), their labels (or None) and the model evaluations used.

        The noise z1 is the first thing drawn from the seeded generator, so two samplers
        called with the same seed start from the same z1 (e.g. DivSDE vs DerODE alone,
        ``sampler={"name": "euler", "steps": 1}``: their difference is what DivSDE adds).
        """
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        labels = self.labels_for(n, label)
        built, _ = sampler_for(self.config, sampler)
        if generator is None and seed is not None:
            generator = torch.Generator().manual_seed(int(seed))
        z, nfe = sample_latents(self.model, built, n, self.latent_shape, labels, generator=generator,
                                batch_size=batch_size, device=self.device, progress=progress)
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

        Returns:
            :class:`flowkit_motion.data.MotionSamples` with positions (n, window, J, 3),
            labels (n,) (-1 for unconditional runs), label names, skeleton and fps.

        Raises:
            ValueError: unknown label (valid ones listed), label on an unconditional run,
                or a sampler that does not fit the objective.

        Example:
            >>> pipe = load("runs/dsdfm")               # doctest: +SKIP
            >>> pipe.sample(4, label="run").positions.shape  # doctest: +SKIP
            (4, 60, 21, 3)
        """
        from flowkit_motion.data import MotionSamples

        z, labels, nfe = self.sample_latents(n, label, sampler, seed, generator, batch_size, progress)
        positions = self.decode(z, snap=snap, batch_size=batch_size)
        ys = np.full(n, -1, dtype=np.int64) if labels is None else labels.numpy().astype(np.int64)
        self.last_nfe = nfe
        return MotionSamples(positions=positions, labels=ys, label_names=list(self.label_names),
                             skeleton=self.skeleton, fps=self.fps)

    # -- output ------------------------------------------------------------------------------
    def save(self, samples: Any, path: Union[str, os.PathLike]) -> Path:
        """Write samples as a sample file (:func:`flowkit_motion.data.save_samples`)."""
        from flowkit_motion.data import save_samples

        return save_samples(path, samples.positions, samples.labels, samples.label_names, samples.skeleton, samples.fps)

    def write_bvh(self, samples: Any, folder: Union[str, os.PathLike]) -> list[Path]:
        """One BVH file per motion, named ``<index>_<label>.bvh`` (:func:`write_bvh_files`)."""
        return write_bvh_files(samples, folder)

    def num_parameters(self) -> dict[str, int]:
        """Parameter counts: ``stage1`` (VQ-VAE incl. codebook), ``stage2`` (drift), ``total``."""
        s1 = int(self.vqvae.num_parameters()["total"])
        s2 = sum(p.numel() for p in self.model.parameters())
        return {"stage1": s1, "stage2": s2, "total": s1 + s2}

    def describe_sampler(self, overrides: Optional[Mapping[str, Any]] = None) -> str:
        _, section = sampler_for(self.config, overrides)
        opts = ", ".join(f"{k}={v}" for k, v in section.items() if k != "name")
        return f"{section['name']}({opts})"


def write_bvh_files(samples: Any, folder: Union[str, os.PathLike], prefix: str = "", order: str = "ZXY",
                    unlabelled: str = "sample") -> list[Path]:
    """Write every motion of ``samples`` as ``folder/<prefix><index>_<label>.bvh``.

    Args:
        samples: :class:`flowkit_motion.data.MotionSamples`.
        folder: output folder (created).
        prefix: file name prefix.
        order: rotation channel order of the BVH files.
        unlabelled: the name used for a motion without a label.

    The files carry the skeleton's rest offsets (a dataset's BVH OFFSETs) when it has them:
    every file has the source hierarchy, and each motion is made rigid at those lengths.

    Returns:
        The written paths, in sample order.
    """
    import re

    from flowkit_motion.data import write_bvh

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    # the source skeleton's own OFFSETs (they travel with the run and the sample file), so
    # the files share the source files' hierarchy instead of each motion's mean bone lengths
    rest = samples.skeleton.rest_offsets
    offsets = None if rest is None else np.asarray(rest, dtype=np.float64)
    paths = []
    for i in range(len(samples.positions)):
        label = re.sub(r"[^A-Za-z0-9_.-]+", "-", samples.label_name(i) or "") or unlabelled
        paths.append(Path(write_bvh(folder / f"{prefix}{i:04d}_{label}.bvh", samples.positions[i], samples.skeleton,
                                    fps=samples.fps, offsets=offsets, order=order)))
    return paths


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
    return MotionPipeline(run_dir, config, meta, vqvae, model, stats, dev)


__all__ = ["MotionPipeline", "load", "write_bvh_files"]
