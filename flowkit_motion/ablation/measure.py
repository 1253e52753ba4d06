"""Train the shared-latent stage-2 methods and measure one row (timing, metrics, displacement).

Timing: in the same process, at a fixed batch ``B``, one warm-up
batch is sampled and discarded, then the ``n / B`` batches that make the evaluated set are
each timed (stage-2 sampling and decoding separately, ``torch.cuda.synchronize`` on a
GPU); the row reports the median batch time and ``B / median`` samples per second.

Displacement (DivSDE over DerODE alone): on the first batch's noise z1 (same labels), the
row's sampler output and ``euler(steps=1)`` (= z1 - v(z1, 1), DerODE's one step) are both
computed; ``latent_std`` is the standard deviation of their difference in the flow's
normalised latent space (the space in which Algorithm 1's displacement is predicted as
about 0.025 * eta at 100 steps), ``motion_m`` the mean per-joint distance of the decoded motions in metres.

Example:
    >>> # trainer = Trainings(out, profile, clips, device); run_dir = trainer.ensure(TRAININGS["dsdfm"])
    >>> # row = measure_row(pipe, spec, profile, evaluator)
"""

from __future__ import annotations

import math
import statistics
import time
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import torch

from flowkit.progress import track
from flowkit.train.hooks import EMASnapshots, load_snapshots
from flowkit_motion.ablation.spec import BASE_TRAINING, TRAININGS, TTQ_GROUP, AblationScale, Row, Training
from flowkit_motion.ablation.state import config_hash
from flowkit_motion.data import MotionSamples
from flowkit_motion.eval import evaluate_samples
from flowkit_motion.method.config import load_config
from flowkit_motion.method.rundir import SNAPSHOTS_DIR, read_meta_or_none
from flowkit_motion.method.stage2 import sampler_for
from flowkit_motion.method.train import train_run
from flowkit_motion.vqvae.presets import get_preset


def stratified_subset(clips: Any, per_label: int, seed: int = 0) -> Any:
    """``per_label`` clips of every action (all of a smaller class), chosen with ``seed``."""
    rng = np.random.default_rng(seed)
    index: list[int] = []
    for c in range(len(clips.label_names)):
        rows = np.nonzero(np.asarray(clips.labels) == c)[0]
        index += rng.choice(rows, size=min(per_label, rows.size), replace=False).tolist()
    return clips.subset(sorted(index))


class Trainings:
    """Stage-2 runs of one ablation, trained on demand and reused when complete.

    Folder: ``<out>/runs/<training id>-<hash>``; the hash covers the resolved method config,
    the ablation profile's data subset and (for every non-base training) the base run's
    hash, so a changed VQ-VAE retrains everything that depends on it.

    Args:
        out: ablation output folder.
        profile: the ablation profile.
        clips: training clips (already subset for the profile).
        device: "cpu" / "cuda" for both stages.
        progress: trainer progress bars.
        log: message sink.
        command: the command line that reruns the ablation (shown in resume hints).
    """

    def __init__(
        self,
        out: Path,
        profile: AblationScale,
        clips: Any,
        device: str,
        progress: Optional[bool],
        log: Callable[[str], None],
        command: Optional[list[str]] = None,
    ) -> None:
        self.command = command
        self.out = Path(out)
        self.profile = profile
        self.clips = clips
        self.device = device
        self.progress = progress
        self.log = log
        self._hashes: dict[str, str] = {}

    def config(self, t: Training) -> dict[str, Any]:
        return load_config(t.config, profile=self.profile.config_profile, overrides=list(t.overrides), cond=t.cond)

    def digest(self, t: Training) -> str:
        if t.id not in self._hashes:
            cfg = self.config(t)
            parts: dict[str, Any] = {
                "config": cfg,
                "clips_per_label": self.profile.clips_per_label,
                "num_clips": len(self.clips),
            }
            if t.id == BASE_TRAINING:
                # the config names the VQ-VAE profile; its settings live in Python, so a changed
                # profile (e.g. GRU -> convolutions) must change the hash too

                parts["stage1_profile"] = get_preset(cfg["stage1"]["preset"]).to_dict()
            else:
                parts["stage1"] = self.digest(TRAININGS[BASE_TRAINING])
            if t.timed:
                parts["snapshots_every_epochs"] = self.profile.ttq_every_epochs
            self._hashes[t.id] = config_hash(parts)
        return self._hashes[t.id]

    def folder(self, t: Training) -> Path:
        return self.out / "runs" / f"{t.id}-{self.digest(t)}"

    def is_complete(self, t: Training) -> bool:
        try:
            data = read_meta_or_none(self.folder(t))
        except ValueError:
            return False  # unreadable: resumed (and rewritten) by ensure
        # runs of older versions wrote complete = true even after an interrupt
        return bool(data and data.get("complete") is True) and not data.get("stage2", {}).get("interrupted", False)

    def ensure(self, t: Training) -> Path:
        """The complete run folder of ``t`` (training it, and the base run first, if needed)."""
        folder = self.folder(t)
        if self.is_complete(t):
            return folder
        stage1_from = None
        if t.id != BASE_TRAINING:
            stage1_from = self.ensure(TRAININGS[BASE_TRAINING])
        self.log(f"[train] {t.id} ({t.label}) -> {folder}")
        # an interrupted earlier attempt continues from its checkpoints (train_run raises
        # RunInterrupted on SIGINT/SIGTERM: finished rows are kept, the rerun resumes this one)
        interrupted_old = self._old_complete(folder)
        hooks = []
        if t.timed:
            hooks.append(EMASnapshots(folder / SNAPSHOTS_DIR, every_epochs=self.profile.ttq_every_epochs))
        train_run(
            self.config(t),
            folder,
            stage1_from=stage1_from,
            progress=self.progress,
            device=self.device,
            resume=folder.exists() and not interrupted_old,
            overwrite=interrupted_old,
            clips=self.clips,
            log=lambda m: self.log(f"  {m}"),
            command=self.command,
            stage2_hooks=hooks,
        )
        return folder

    @staticmethod
    def _old_complete(folder: Path) -> bool:
        """A folder an older version marked complete although it was interrupted: retrain it."""
        try:
            return bool((read_meta_or_none(folder) or {}).get("complete"))
        except ValueError:
            return False


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def num_params(module: torch.nn.Module) -> int:
    return int(sum(p.numel() for p in module.parameters()))


def _train_summary(pipe: Any) -> dict[str, Any]:
    meta = pipe.meta
    s2 = meta.get("stage2", {})
    return {
        "stage2_train_s": meta.get("times", {}).get("stage2_s"),
        "stage1_train_s": meta.get("times", {}).get("stage1_s"),
        "stage1_reused": "copied_from" in meta.get("stage1", {}),
        "trainer_wall_s": s2.get("wall_seconds"),
        "steps": s2.get("steps"),
        "epochs": pipe.config["stage2"]["train"].get("epochs"),
        "final_loss": s2.get("final_loss"),
        "params_stage2": num_params(pipe.model),
        "params_stage1": num_params(pipe.vqvae),
        "coupler": pipe.config["stage2"]["coupler"]["name"],
        "objective": dict(pipe.config["stage2"]["objective"]),
        "latent": pipe.config["stage2"]["latent"],
        "train_device": meta.get("device"),
    }


def measure_row(
    pipe: Any,
    row: Row,
    profile: AblationScale,
    evaluator: Any,
    progress: Optional[bool] = False,
) -> dict[str, Any]:
    """Sample ``profile.n`` motions with the row's sampler, time them, evaluate them.

    Returns:
        A dict with ``sampler`` (the options actually used), ``timing``, ``nfe``,
        ``metrics`` (generated: metric -> mean/interval/values), ``real`` (the protocol's
        Real row), ``reconstruction`` (its Reconstruction row: the run's VQ-VAE on the
        same test windows, with the row's snap setting), ``plausibility`` (foot skating, jerk,
        bone lengths, ... of the Real, Reconstruction and generated motions, per action:
        :func:`flowkit_motion.eval.plausibility_table.plausibility_rows`), ``mode``,
        ``displacement`` (when asked), ``train`` (training summary).
    """
    n, B = profile.n, profile.batch
    if n % B:
        raise ValueError(f"profile {profile.name!r}: n={n} must be a multiple of batch={B}")
    _, section = sampler_for(pipe.config, row.sampler or None)  # raises on an incompatible pair
    labels = pipe.labels_for(n, None)  # conditional: every action equally often
    snap = pipe.config["stage2"]["snap_to_codebook"] if row.snap is None else row.snap
    device = pipe.device

    def batch(i: int, g: torch.Generator) -> tuple[np.ndarray, float, float, int]:
        lab = None if labels is None else labels[i * B : (i + 1) * B]
        _sync(device)
        t0 = time.perf_counter()
        z, _, nfe = pipe.sample_latents(B, label=lab, sampler=row.sampler or None, seed=None, generator=g, batch_size=B)
        _sync(device)
        t1 = time.perf_counter()
        x = pipe.decode(z, snap=snap, batch_size=B)
        _sync(device)
        return x, t1 - t0, time.perf_counter() - t1, nfe

    batch(0, torch.Generator().manual_seed(profile.seed + 999))  # warm-up (discarded)
    # one generator per batch, seeded by (seed, batch index): z1 is the first draw of each, so
    # batch i starts from the same noise in EVERY row whatever randomness the sampler uses
    # afterwards (DivSDE draws per step, euler draws none): rows are paired comparisons
    xs, sample_t, decode_t, nfes = [], [], [], []
    for i in track(range(n // B), f"sample {row.id}", unit="batch", progress=progress):
        x, ts, td, nfe = batch(i, batch_generator(profile.seed, i))
        xs.append(x)
        sample_t.append(ts)
        decode_t.append(td)
        nfes.append(nfe)
    total = [a + b for a, b in zip(sample_t, decode_t)]
    med = statistics.median(total)
    timing = {
        "batch": B,
        "repeats": len(total),
        "warmup_batches": 1,
        "inference_s": med,
        "samples_per_s": B / med if med > 0 else math.inf,
        "sample_s": statistics.median(sample_t),
        "decode_s": statistics.median(decode_t),
        "inference_s_all": total,
    }
    positions = np.concatenate(xs)
    ys, _ = pipe.split_condition(labels, n)
    samples = MotionSamples(
        positions=positions, labels=ys, label_names=list(pipe.label_names), skeleton=pipe.skeleton, fps=pipe.fps
    )
    t0 = time.perf_counter()
    res = evaluate_samples(
        samples,
        data=pipe.config["data"]["name"],
        n=n,
        repeats=profile.repeats,
        seed=profile.seed,
        evaluator=evaluator,
        name=row.id,
        diversity_pairs=profile.diversity_pairs,
        multimodality_pairs=profile.multimodality_pairs,
        kid_subsets=profile.kid_subsets,
        reconstruct=lambda x: pipe.reconstruct(x, snap=snap),
        reconstruct_note=pipe.describe_reconstruction(snap),
    )
    out: dict[str, Any] = {
        "sampler": section,
        "snap": snap,
        "nfe_per_batch": statistics.median(nfes),
        "timing": timing,
        "metrics": res["rows"][row.id],
        "real": res["rows"]["Real"],
        "mode": res["mode"],
        "reconstruction": res["rows"].get("Reconstruction"),
        "plausibility": res.get("plausibility"),
        "eval": {
            "n": n,
            "repeats": profile.repeats,
            "evaluator": res["evaluator"],
            "notes": res["notes"],
            "seconds": time.perf_counter() - t0,
        },
        "train": _train_summary(pipe),
    }
    if row.displacement:
        out["displacement"] = displacement(pipe, row, profile, labels, snap)
    return out


@torch.no_grad()
def measure_curve(
    pipe: Any,
    row: Row,
    profile: AblationScale,
    evaluator: Any,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """FID of every EMA snapshot of a timed training against its stage-2 training seconds.

    Each snapshot's weights are loaded into ``pipe``'s network; ``profile.ttq_n`` motions
    (every action equally often) are sampled with the run's own sampler from the same
    noise (one generator seeded with ``profile.seed``) and evaluated with ONE repeat of
    the protocol against the same reference set (``seed``), so the points of all curves
    differ only by the weights. All of it happens after training: the training clock
    the snapshots carry never saw it.

    Returns:
        A dict with ``sampler`` (resolved options), ``snap``, ``nfe_per_batch``, ``curve``
        (one entry per snapshot: ``step``, ``epoch``, ``train_s``, ``fid``, ``eval_s``),
        ``eval`` (n, repeats, evaluator), ``train`` (training summary) and ``final_fid``.

    Raises:
        ValueError: the run has no snapshots (it was not trained as a timed training).
    """
    folder = Path(pipe.run_dir) / SNAPSHOTS_DIR
    snapshots = load_snapshots(folder, weights=True)
    if not snapshots:
        raise ValueError(f"{folder}: no EMA snapshots; {row.training} must be trained with snapshots")
    _, section = sampler_for(pipe.config, row.sampler or None)
    n, B = profile.ttq_n, profile.batch
    labels = pipe.labels_for(n, None)
    ys, _ = pipe.split_condition(labels, n)
    snap = pipe.config["stage2"]["snap_to_codebook"] if row.snap is None else row.snap
    final = {k: v.clone() for k, v in pipe.model.state_dict().items()}
    curve, nfes, ev_desc = [], [], None
    try:
        for s in snapshots:
            t0 = time.perf_counter()
            pipe.model.load_state_dict(s["ema"])
            z, _, nfe = pipe.sample_latents(
                n,
                label=labels,
                sampler=row.sampler or None,
                seed=None,
                generator=torch.Generator().manual_seed(profile.seed),
                batch_size=B,
            )
            samples = MotionSamples(
                positions=pipe.decode(z, snap=snap, batch_size=B),
                labels=ys,
                label_names=list(pipe.label_names),
                skeleton=pipe.skeleton,
                fps=pipe.fps,
            )
            res = evaluate_samples(
                samples,
                data=pipe.config["data"]["name"],
                n=n,
                repeats=1,
                seed=profile.seed,
                evaluator=evaluator,
                name=row.id,
                diversity_pairs=profile.diversity_pairs,
                multimodality_pairs=profile.multimodality_pairs,
                kid_subsets=1,
                plausibility=False,  # a curve point is its FID; the row's own measurement has the rest
            )
            fid = float(res["rows"][row.id]["fid"]["mean"])
            ev_desc = res["evaluator"]
            nfes.append(nfe / max(1, -(-n // B)))
            curve.append(
                {
                    "step": s["step"],
                    "epoch": s["epoch"],
                    "train_s": s["train_seconds"],
                    "fid": fid,
                    "eval_s": time.perf_counter() - t0,
                }
            )
            log(f"  [curve] {row.id}: step {s['step']} ({s['train_seconds']:.1f} s of training): FID {fid:.3f}")
    finally:
        pipe.model.load_state_dict(final)  # the pipe keeps the run's own (final) weights
    return {
        "sampler": section,
        "snap": snap,
        "nfe_per_batch": statistics.median(nfes),
        "curve": curve,
        "eval": {"n": n, "repeats": 1, "evaluator": ev_desc, "every_epochs": profile.ttq_every_epochs},
        "train": _train_summary(pipe),
        "final_fid": curve[-1]["fid"],
    }


@torch.no_grad()
def displacement(
    pipe: Any, row: Row, profile: AblationScale, labels: Optional[torch.Tensor], snap: bool
) -> dict[str, Any]:
    """What the row's sampler adds over DerODE's one step, on the same z1 (see the module docstring)."""
    B = profile.batch
    g = torch.Generator().manual_seed(profile.seed + 12345)
    z1 = torch.randn((B, *pipe.latent_shape), generator=g).to(pipe.device)
    cond = None if labels is None else labels[:B].to(pipe.device)
    built, section = sampler_for(pipe.config, row.sampler or None)
    one, _ = sampler_for(pipe.config, {"name": "euler", "steps": 1})
    z_s = built.run(pipe.model, z1, cond=cond, generator=g).samples.float()
    z_1 = one.run(pipe.model, z1, cond=cond).samples.float()
    d = (z_s - z_1).cpu()
    x_s = pipe.decode(z_s, snap=snap, batch_size=B)
    x_1 = pipe.decode(z_1, snap=snap, batch_size=B)
    motion = float(np.linalg.norm(x_s - x_1, axis=-1).mean())
    # Algorithm 1's displacement on a Gaussian toy: about 0.025 * eta at N = 100 steps
    predicted = None
    if section.get("name") == "divsde":
        n_steps, eta = int(section.get("steps", 100)), float(section.get("eta", 0.1))
        predicted = {10: 0.29, 100: 0.025, 1000: 0.0025}.get(n_steps)
        predicted = None if predicted is None else predicted * eta
    return {
        "latent_std": float(d.std()),
        "latent_abs_max": float(d.abs().max()),
        "motion_m": motion,
        "notes_prediction": predicted,
        "batch": B,
    }


def batch_generator(seed: int, index: int) -> torch.Generator:
    """The generator of evaluated batch ``index``: seeded by (seed, index) through numpy's SeedSequence.

    Example:
        >>> a = torch.randn(3, generator=batch_generator(0, 2))
        >>> bool((a == torch.randn(3, generator=batch_generator(0, 2))).all())
        True
    """
    return torch.Generator().manual_seed(
        int(np.random.SeedSequence([seed, index]).generate_state(1, np.uint64)[0] >> 1)
    )


def plan_digest(row: Row, training_digest: str, profile: AblationScale) -> str:
    """The measurement hash of a row: it ignores the row id, so identical measurements share it."""
    p = profile.to_dict()
    p.pop("description", None)
    for k in ("table3_steps", "steps", "etas"):
        p.pop(k, None)  # these choose rows; a row's own steps/eta sit in its sampler
    ttq = {k: p.pop(k) for k in ("ttq_n", "ttq_every_epochs")}  # only the curves depend on them
    parts = {
        "training": training_digest,
        "sampler": row.sampler,
        "snap": row.snap,
        "displacement": row.displacement,
        "profile": p,
        "version": MEASURE_VERSION,
    }
    if row.group == TTQ_GROUP:
        parts.update(ttq, curve_version=CURVE_VERSION)
    return config_hash(parts)


MEASURE_VERSION = 2  # bump when measure_row changes what it computes (2: one generator per batch)
CURVE_VERSION = 1  # bump when measure_curve changes what it computes

__all__ = [
    "CURVE_VERSION",
    "MEASURE_VERSION",
    "Trainings",
    "batch_generator",
    "displacement",
    "measure_curve",
    "measure_row",
    "num_params",
    "plan_digest",
    "stratified_subset",
]
