"""Evaluate a sample file or a trained run and write the result next to it (``flowkit-motion evaluate``).

Example::

    from flowkit_motion.eval.source import evaluate_source
    result, paths = evaluate_source(samples="samples.npz", n=1000, repeats=20)
    result, paths = evaluate_source(run="runs/dsdfm", n=1000)     # samples the run first
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Optional, Union

PathLike = Union[str, "os.PathLike[str]"]


def evaluate_source(
    samples: Optional[PathLike] = None,
    run: Optional[PathLike] = None,
    *,
    data: Optional[str] = None,
    root: Optional[str] = None,
    n: int = 1000,
    repeats: int = 20,
    seed: int = 0,
    evaluator: Optional[PathLike] = None,
    label: Any = None,
    name: Optional[str] = None,
    out: Optional[PathLike] = None,
    log: Callable[[str], None] = print,
) -> tuple[dict[str, Any], list[Path]]:
    """The metrics of one sample file or of ``n`` motions sampled from one run, written as JSON + Markdown.

    Args:
        samples: a sample file (exactly one of ``samples`` / ``run``).
        run: a trained run folder; ``n`` motions are sampled from it with ``seed``.
        data: dataset / evaluator name (default: from the samples' skeleton).
        root: dataset location.
        n, repeats, seed: motions per set and repeat, repeats, seed
            (:func:`flowkit_motion.eval.evaluate_samples`).
        evaluator: an evaluator file (default: the cached one, trained if missing).
        label: with ``run``: the action of every sample (default: every action equally often).
        name: row name (default: "Generated", or the run folder's name).
        out: output prefix; writes ``PREFIX.json`` and ``PREFIX.md`` (default:
            ``<samples>.eval`` next to the sample file, or ``RUN/eval/metrics``).
        log: progress lines.

    Returns:
        ``(result, [json path, markdown path])``.

    Raises:
        ValueError: neither or both of ``samples`` and ``run``.
    """
    from flowkit_motion.eval.evaluator import MotionEvaluator
    from flowkit_motion.eval.protocol import evaluate_samples, write_result

    if (samples is None) == (run is None):
        raise ValueError("evaluate: give exactly one of samples (a sample file) or run (a run folder)")
    if samples is not None:
        from flowkit_motion.data import load_samples

        motions = load_samples(samples)
        default_out = Path(samples).with_suffix("")
        default_out = default_out.with_name(default_out.name + ".eval")
        name = name or "Generated"
    else:
        from flowkit_motion.method.pipeline import load

        run_dir = Path(run)
        pipe = load(run_dir)
        log(f"[evaluate] sampling {n} motions from {run_dir} ({pipe.describe_sampler()})")
        motions = pipe.sample(n, label=label, seed=seed)
        default_out = run_dir / "eval" / "metrics"
        name = name or run_dir.name
    ev = MotionEvaluator.load(evaluator) if evaluator else None
    result = evaluate_samples(motions, data=data, n=n, repeats=repeats, seed=seed, evaluator=ev, root=root,
                              name=name, log=log)
    prefix = Path(out) if out else default_out
    paths = write_result(result, prefix.with_name(prefix.name + ".json"), prefix.with_name(prefix.name + ".md"))
    return result, [Path(p) for p in paths]


__all__ = ["evaluate_source"]
