"""Evaluate a sample file or a trained run and write the result next to it (``flowkit-motion evaluate``).

Example::

    from flowkit_motion.eval.source import evaluate_source
    result, paths = evaluate_source(samples="samples.npz", n=1000, repeats=20)
    result, paths = evaluate_source(run="runs/dsdfm", n=1000)     # samples the run first
    result, paths = evaluate_source(pretrained="dsdfm-bandai", n=1000)
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Optional, Union

from flowkit.guidance import check_guidance_scale
from flowkit.outputs import check_output_file
from flowkit_motion.data import load_samples
from flowkit_motion.data.datasets import dataset_options
from flowkit_motion.eval.evaluator import MotionEvaluator
from flowkit_motion.eval.protocol import evaluate_samples, write_result
from flowkit_motion.eval.registry import load_evaluator
from flowkit_motion.eval.shipped import pretrained_evaluators
from flowkit_motion.method.packed import load_pretrained, recommended_sampling
from flowkit_motion.method.pipeline import load

PathLike = Union[str, "os.PathLike[str]"]


def evaluate_source(
    samples: Optional[PathLike] = None,
    run: Optional[PathLike] = None,
    *,
    pretrained: Optional[PathLike] = None,
    data: Optional[str] = None,
    root: Optional[str] = None,
    n: int = 1000,
    repeats: int = 20,
    seed: int = 0,
    evaluator: Any = None,
    style_evaluator: Any = None,
    label: Any = None,
    style: Any = None,
    guidance: Optional[float] = None,
    snap: Optional[bool] = None,
    reconstruct_from: Optional[PathLike] = None,
    name: Optional[str] = None,
    out: Optional[PathLike] = None,
    log: Callable[[str], None] = print,
    data_options: Optional[dict[str, Any]] = None,
    plausibility: bool = True,
    feet: Optional[list[str]] = None,
    foot_lock: bool = False,
    overwrite: bool = True,
) -> tuple[dict[str, Any], list[Path]]:
    """The metrics of one sample file or of ``n`` motions sampled from one run, written as JSON + Markdown.

    A run (or pretrained model) also gets the Reconstruction row: the Real row's test
    windows through its own VQ-VAE; a sample file gets it with ``reconstruct_from``.

    Args:
        samples: a sample file (exactly one of ``samples`` / ``run`` / ``pretrained``).
        run: a trained run folder; ``n`` motions are sampled from it with ``seed``.
        pretrained: a pretrained model (shipped name or packed folder): sampled with its
            recommended guidance and snap settings and evaluated with the evaluators
            shipped with it (unless ``evaluator`` / ``style_evaluator`` are given).
        data: dataset / evaluator name (default: a run's own ``data.name``, else from the
            samples' skeleton).
        root: dataset location (default: a run's own ``data.root`` when ``data`` is its dataset).
        n, repeats, seed: motions per set and repeat, repeats, seed
            (:func:`flowkit_motion.eval.evaluate_samples`).
        evaluator: an evaluator file or :class:`MotionEvaluator` (default: the cached one,
            trained if missing).
        style_evaluator: the same for the style-accuracy column of samples that carry styles.
        label, style: with a run: the action / style of every sample (default: every one
            equally often).
        guidance: with a run: classifier-free guidance scale (default: plain conditional sampling).
        snap: with a run: snap generated and reconstructed latents to the codebook
            (default: the run's setting).
        reconstruct_from: with ``samples``: the run whose VQ-VAE gives the Reconstruction row.
        name: row name (default: "Generated", or the run folder's name).
        overwrite: False refuses existing ``PREFIX.json`` / ``PREFIX.md`` before any work
            (:class:`flowkit.outputs.OutputExistsError`; the command line's default).
        out: output prefix; writes ``PREFIX.json`` and ``PREFIX.md`` (default:
            ``<samples>.eval`` next to the sample file, ``RUN/eval/metrics``, or
            ``<model>.eval/metrics`` in the working folder for a pretrained model).
        log: progress lines.
        data_options: loader options of the dataset (a bvh-folder's ``label_pattern``, ...);
            with a run they update the run's own ``[data]`` options.
        plausibility, feet: measure foot skating, jerk, bone lengths, ... (on by default),
            with these foot joints (default: by name); ``foot_lock`` adds the row of the
            motions after the foot-lock clean-up.

    Returns:
        ``(result, [json path, markdown path])``.

    Raises:
        ValueError: not exactly one source, a sampling option given with ``samples``,
            ``reconstruct_from`` given with a run, a bad label / style / guidance
            (the message starts with the argument's name), or an evaluator whose skeleton
            is not the run's (checked before sampling; the message names both).
    """
    if sum(x is not None for x in (samples, run, pretrained)) != 1:
        raise ValueError("evaluate: give exactly one of samples (a sample file), run (a run folder) or pretrained")
    if guidance is not None:
        check_guidance_scale(guidance, "guidance")
    pipe = None
    if samples is not None:
        given = {"label": label, "style": style, "guidance": guidance, "snap": snap}
        for opt, value in given.items():
            if value is not None:
                raise ValueError(
                    f"{opt}: applies only when sampling a run or a pretrained model; the samples in "
                    f"{samples} are already drawn"
                )
        motions = load_samples(samples)
        default_out = Path(samples).with_suffix("")
        default_out = default_out.with_name(default_out.name + ".eval")
        _refuse_existing(out or default_out, overwrite)
        name = name or "Generated"
        if reconstruct_from is not None:
            pipe = load(reconstruct_from)
    else:
        if reconstruct_from is not None:
            raise ValueError("reconstruct_from: applies to a sample file; a run is reconstructed with its own VQ-VAE")
        if pretrained is not None:
            pipe = load_pretrained(pretrained)
            run_dir = pipe.run_dir
            guidance, snap = recommended_sampling(pipe, guidance, snap)
            shipped_action, shipped_style = pretrained_evaluators(run_dir)
            evaluator = evaluator or shipped_action
            style_evaluator = style_evaluator or shipped_style
            default_out = Path(f"{run_dir.name}.eval") / "metrics"
        else:
            run_dir = Path(run)
            pipe = load(run_dir)
            default_out = run_dir / "eval" / "metrics"
            data, root, data_options = run_dataset(pipe.config["data"], data, root, data_options)
            # the evaluator first: a missing one is trained now, and a wrong skeleton fails before sampling
            evaluator = (
                MotionEvaluator.load(evaluator) if isinstance(evaluator, (str, os.PathLike)) else evaluator
            ) or load_evaluator(data, root=root, log=log, data_options=data_options)
            evaluator.check_skeleton(pipe.skeleton, f"run {run_dir}")
        _refuse_existing(out or default_out, overwrite)
        log(f"[evaluate] sampling {n} motions from {run_dir} ({pipe.describe_sampler()})")
        motions = pipe.sample(n, label=label, seed=seed, style=style, guidance=guidance, snap=snap)
        name = name or run_dir.name

    def as_evaluator(e: Any) -> Optional[MotionEvaluator]:
        return e if e is None or isinstance(e, MotionEvaluator) else MotionEvaluator.load(e)

    recon: dict[str, Any] = {}
    if pipe is not None:
        recon = dict(
            reconstruct=lambda x: pipe.reconstruct(x, snap=snap), reconstruct_note=pipe.describe_reconstruction(snap)
        )
    result = evaluate_samples(
        motions,
        data=data,
        n=n,
        repeats=repeats,
        seed=seed,
        evaluator=as_evaluator(evaluator),
        root=root,
        name=name,
        log=log,
        style_evaluator=as_evaluator(style_evaluator),
        data_options=data_options,
        plausibility=plausibility,
        feet=feet,
        foot_lock=foot_lock,
        **recon,
    )
    prefix = Path(out) if out else default_out
    paths = write_result(result, prefix.with_name(prefix.name + ".json"), prefix.with_name(prefix.name + ".md"))
    return result, [Path(p) for p in paths]


def _refuse_existing(prefix: PathLike, overwrite: bool) -> None:
    prefix = Path(prefix)
    for suffix in (".json", ".md"):
        check_output_file(prefix.with_name(prefix.name + suffix), overwrite)


def run_dataset(
    section: dict[str, Any], data: Optional[str], root: Optional[PathLike], data_options: Optional[dict[str, Any]]
) -> tuple[str, Optional[PathLike], dict[str, Any]]:
    """The dataset a run is evaluated on: its own ``[data]`` section, unless ``data`` names another.

    Args:
        section: the run config's ``data`` section.
        data, root, data_options: what the caller asked for (None: the run's own).

    Returns:
        ``(dataset name, root or None, loader options)``.

    Example:
        >>> run_dataset({"name": "bvh-folder", "root": "mine", "label_pattern": "(?P<label>.+)_"}, None, None, None)
        ('bvh-folder', 'mine', {'label_pattern': '(?P<label>.+)_'})
        >>> run_dataset({"name": "bvh-folder", "root": "mine"}, "bandai-namco-2", None, None)
        ('bandai-namco-2', None, {})
    """
    if data is not None and data != section["name"]:
        return data, root, dict(data_options or {})
    own = dict(dataset_options(section), **(data_options or {}))
    return section["name"], root if root is not None else (section.get("root") or None), own


__all__ = ["evaluate_source", "run_dataset"]
