"""The evaluation protocol: generated motions against real ones, R repeats, 95% intervals.

Per repeat r (seed + r):
1. G: ``n`` generated motions (all of them when the file has exactly ``n``; otherwise a
   random subset of ``n``, stratified by label so the file's label proportions are kept;
   fewer than ``n`` is an error).
2. Reference set (train split) and "Real" set (test split): ``n`` real windows each, with
   the label histogram of G (conditional) or of the train split (unconditional), drawn
   per class without replacement from a pool of random 60-frame windows of every clip
   (``windows_per_clip`` per clip, fixed per seed and cached with their features).
3. Rows. Generated: FID(G, ref), KID(G, ref), precision / recall (ref vs G), diversity(G),
   and for labelled G accuracy (labels vs the evaluator's argmax) and multimodality(G).
   Real: the same with the test windows in place of G (the paper's Table 2 "Real" row).
   Reconstruction (when a ``reconstruct`` function is given, e.g. a run's VQ-VAE
   decode(encode(x))): the Real row's very test windows passed through it, scored with the
   same random draws as the Real row: what stage 1 alone can reach, the bound a stage-2
   model's Generated row is compared against.
   KID of a set whose class counts were fixed to the reference's (the Real row; labelled G)
   uses the label-stratified unbiased estimator (:func:`flowkit.metrics.stratified_mmd2`):
   the plain one is biased negative for label-matched sets.
4. Plausibility (foot skating, jerk, bone lengths, ...; on by default): the same three rows
   measured on every motion, per action (:mod:`flowkit_motion.eval.plausibility_table`).

Each metric is reported as mean and 1.96 * std / sqrt(R) over the repeats.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable, Optional, Sequence, Union

import numpy as np
import torch

from flowkit import metrics as M
from flowkit.checks import check_positive_int
from flowkit.fileio import atomic_write_text
from flowkit_motion.data import MotionSamples, load_dataset, load_samples
from flowkit_motion.data.datasets import dataset_options
from flowkit_motion.eval.evaluator import MotionEvaluator
from flowkit_motion.eval.plausibility import foot_joints
from flowkit_motion.eval.plausibility_table import plausibility_markdown, plausibility_rows
from flowkit_motion.eval.pools import draw_matched, real_pool, reconstructed_pool, stratified_counts, subsample
from flowkit_motion.eval.registry import BY_SKELETON, load_evaluator

UNCONDITIONAL = ("fid", "kid", "precision", "recall", "diversity")
CONDITIONAL = ("fid", "kid", "precision", "recall", "diversity", "accuracy", "multimodality")
TITLES = {
    "fid": "FID ↓",
    "kid": "KID ↓",
    "precision": "Precision ↑",
    "recall": "Recall ↑",
    "diversity": "Diversity →",
    "accuracy": "Accuracy ↑",
    "multimodality": "Multimodality →",
    "style_accuracy": "Style acc. ↑",
}
GEN_STREAM = 1_000_003  # seed offset of the generated-set random stream


# -------------------------------------------------------------------- metrics of one set
def _set_metrics(
    feats: torch.Tensor,
    logits: Optional[torch.Tensor],
    labels: Optional[torch.Tensor],
    ref: torch.Tensor,
    g: torch.Generator,
    opts: dict[str, Any],
    matched: Optional[tuple[torch.Tensor, torch.Tensor]] = None,
    style: Optional[tuple[torch.Tensor, torch.Tensor]] = None,
) -> dict[str, float]:
    """Metrics of one set against the reference. ``matched``: (labels, ref labels) when the
    set's class counts were fixed to the reference's (then KID uses the stratified estimator).
    ``style``: (style-evaluator logits, style labels) of the set, for its style accuracy."""
    p, r = M.precision_recall(ref, feats, k=opts["k"])
    m = min(len(feats), len(ref), 1000)
    if (
        matched is not None and len(feats) == len(ref) == m and not bool((torch.bincount(matched[0]) == 1).any())
    ):  # a class of 1 has no within pairs
        kid = M.kid(feats, ref, labels_x=matched[0], labels_y=matched[1])
    else:
        kid = M.kid(feats, ref, num_subsets=opts["kid_subsets"], subset_size=m, generator=g)
    out = {
        "fid": M.fid(feats, ref),
        "kid": kid,
        "precision": p,
        "recall": r,
        "diversity": M.diversity(feats, num_pairs=opts["diversity_pairs"], generator=g),
    }
    if labels is not None:
        out["accuracy"] = M.accuracy(logits, labels)
        out["multimodality"] = M.multimodality(feats, labels, num_pairs=opts["multimodality_pairs"], generator=g)
    if style is not None:
        out["style_accuracy"] = M.accuracy(style[0], style[1])
    return out


# -------------------------------------------------------------------- public entry
def evaluate_samples(
    samples: Any,
    data: Optional[str] = None,
    n: int = 1000,
    repeats: int = 20,
    seed: int = 0,
    evaluator: Optional[MotionEvaluator] = None,
    root: Any = None,
    name: str = "Generated",
    windows_per_clip: int = 3,
    diversity_pairs: int = 200,
    multimodality_pairs: int = 20,
    kid_subsets: int = 100,
    k: int = 3,
    use_cache: bool = True,
    log: Optional[Callable[[str], None]] = None,
    reconstruct: Optional[Callable[[np.ndarray], np.ndarray]] = None,
    reconstruct_note: str = "",
    style_evaluator: Optional[MotionEvaluator] = None,
    data_options: Optional[dict[str, Any]] = None,
    plausibility: bool = True,
    feet: Optional[Sequence[str]] = None,
    foot_lock: bool = False,
) -> dict[str, Any]:
    """Evaluate generated motions with the paper's metrics (see the module docstring).

    Args:
        samples: a :class:`flowkit_motion.data.MotionSamples` or the path of a sample file.
        data: dataset / evaluator name; default from the samples' skeleton
            ("bandai-namco-2" skeleton -> "bandai-namco-2", "smpl-24" -> "humanact12").
        n: motions per set and repeat (the file needs at least n).
        repeats: R.
        seed: first seed; repeat r uses seed + r.
        evaluator: a MotionEvaluator to use instead of ``load_evaluator(data)``.
        root: dataset location (HumanAct12 needs one).
        name: row name of the generated set.
        windows_per_clip: random windows per real clip in the pool real sets are drawn from.
        diversity_pairs / multimodality_pairs: S_d / S_l.
        kid_subsets: KID subsets; k: precision/recall neighbour rank.
        use_cache: cache real-window features under cache_dir()/eval-features.
        log: progress lines.
        reconstruct: optional motions -> motions function (a run's VQ-VAE round trip,
            :meth:`flowkit_motion.method.pipeline.MotionPipeline.reconstruct`); adds the
            ``Reconstruction`` row.
        reconstruct_note: what ``reconstruct`` is (added to the notes).
        style_evaluator: the style recogniser for samples that carry styles (default:
            ``load_evaluator(data, target="style")``, trained once if missing); adds the
            ``style_accuracy`` column (every row: the real windows' own styles).
        data_options: loader options of ``data`` (a bvh-folder's ``label_pattern``, ...):
            how the real clips are read and which cached evaluator is theirs.
        plausibility: also measure foot skating, jerk, bone lengths, ... of the Real,
            Reconstruction and generated motions (:func:`plausibility_rows`).
        feet: the joints that touch the floor (default: by name; ``--feet``).
        foot_lock: add a plausibility row of the generated motions after the foot-lock
            clean-up (:mod:`flowkit_motion.eval.footlock`; ``--foot-lock``), beside the model's own.

    Returns:
        {"data", "evaluator", "mode" ("conditional" | "unconditional"), "n", "repeats",
        "seed", "metrics" (column order), "rows": {"Real": {metric: {"mean", "interval",
        "repeats", "values"}}, ["Reconstruction": {...}], name: {...}}, "notes": [...],
        "plausibility": :func:`plausibility_rows`'s result (unless ``plausibility`` is False)}.

    Example:
        >>> res = evaluate_samples("samples.npz", n=600, repeats=20)   # doctest: +SKIP
        >>> print(to_markdown(res))                                      # doctest: +SKIP
    """
    if isinstance(samples, (str, os.PathLike)):
        samples = load_samples(samples)
    if not isinstance(samples, MotionSamples):
        raise TypeError(f"samples must be MotionSamples or a sample-file path, got {type(samples).__name__}")
    for arg, v in (
        ("n", n),
        ("repeats", repeats),
        ("windows_per_clip", windows_per_clip),
        ("diversity_pairs", diversity_pairs),
        ("multimodality_pairs", multimodality_pairs),
        ("kid_subsets", kid_subsets),
        ("k", k),
    ):
        check_positive_int(v, arg)
    if name in ("Real", "Reconstruction"):
        raise ValueError(f"name: {name!r} is a real-data row; choose another row name")
    if data is None:
        data = BY_SKELETON.get(samples.skeleton.name)
        if data is None:
            raise ValueError(
                f"samples: no evaluator for skeleton {samples.skeleton.name!r}; pass data= "
                f"(known: {sorted(set(BY_SKELETON.values()))}; a folder's: data='bvh-folder' and root)"
            )
    opts = dataset_options({**(data_options or {}), "name": data})  # an option data's loader lacks: an error
    # training a missing evaluator takes a minute or two: say so even when the caller passed no log
    ev = evaluator or load_evaluator(data, root=root, log=log or print, data_options=opts)
    ev.check_samples(samples, str(samples.path) if samples.path else "samples")
    notes: list[str] = []
    if foot_lock and not plausibility:
        raise ValueError("foot_lock: its row is a plausibility row; it needs plausibility on")
    if plausibility:
        try:  # a bad --feet fails before the features are computed
            foot_joints(samples.skeleton, feet)
        except ValueError as exc:
            if feet is not None:
                raise
            plausibility = False  # a skeleton without named feet still gets the other metrics
            notes.append(f"plausibility not measured: {exc}")
    total = len(samples)
    if total < n:
        raise ValueError(
            f"samples: {total} motions but n={n} were requested; pass n={total} or generate more (no silent truncation)"
        )
    labels_all = torch.from_numpy(np.asarray(samples.labels, dtype=np.int64))
    conditional = bool((labels_all >= 0).all())
    metric_names = CONDITIONAL if conditional else UNCONDITIONAL
    styled = samples.styles is not None and len(samples.styles) > 0 and bool((np.asarray(samples.styles) >= 0).all())
    if styled:
        style_ev = style_evaluator or load_evaluator(
            data, root=root, log=log or print, target="style", data_options=opts
        )
        if list(samples.style_names) != style_ev.label_names:
            raise ValueError(
                f"samples: style names {list(samples.style_names)} differ from the style evaluator's "
                f"{style_ev.label_names}"
            )
        styles_all = torch.from_numpy(np.asarray(samples.styles, dtype=np.int64))
        metric_names = metric_names + ("style_accuracy",)
    if n > 1000:
        notes.append(
            f"n={n} > 1000: KID averages {kid_subsets} random subsets of 1000 with the plain estimator "
            "(the label-stratified one needs the full sets)"
        )
    if n < diversity_pairs:
        raise ValueError(
            f"n={n} is fewer than diversity_pairs={diversity_pairs} (each pair needs a distinct first sample)"
        )
    metric_opts = dict(
        k=k, kid_subsets=kid_subsets, diversity_pairs=diversity_pairs, multimodality_pairs=multimodality_pairs
    )

    gen_f, gen_l = ev.features_and_logits(samples.positions)
    train = load_dataset(data, split="train", root=root, **opts)
    ev.check_skeleton(train.skeleton, f"data {data} ({train.source})")
    test = load_dataset(data, split="test", root=root, **opts)
    if log:
        log(f"[evaluate] {total} samples; real pools: {len(train)} train / {len(test)} test clips x {windows_per_clip}")
    tr_f, _, tr_y = real_pool(ev, train, "train", windows_per_clip, seed, use_cache)
    te_f, te_l, te_y = real_pool(ev, test, "test", windows_per_clip, seed + 1, use_cache)
    C = ev.num_classes
    gen_style = te_style = rec_style = None
    if styled:
        gen_style = style_ev.logits(samples.positions)
        te_style = real_pool(style_ev, test, "test", windows_per_clip, seed + 1, use_cache)[1]
        te_s = torch.from_numpy(np.tile(np.asarray(test.styles, dtype=np.int64), windows_per_clip))
    rec_f = rec_l = None
    if reconstruct is not None:
        if log:
            log(
                f"[evaluate] reconstructing the {len(te_f)} test windows"
                f"{': ' + reconstruct_note if reconstruct_note else ''}"
            )
        pools = reconstructed_pool([ev, style_ev] if styled else [ev], test, windows_per_clip, seed + 1, reconstruct)
        rec_f, rec_l = pools[0]
        if styled:
            rec_style = pools[1][1]
        notes.append(
            "Reconstruction: the Real row's test windows through " + (reconstruct_note or "the given reconstruction")
        )

    if conditional:
        counts_all = stratified_counts(torch.bincount(labels_all, minlength=C), n)
        too_few = [ev.label_names[c] for c in range(C) if 0 < counts_all[c] < multimodality_pairs]
        if too_few:
            raise ValueError(
                f"samples: classes {too_few} have fewer than multimodality_pairs={multimodality_pairs} "
                "motions; multimodality needs that many per class"
            )
    rows_gen, rows_real, rows_rec = [], [], []
    for r in range(repeats):
        # two streams: g draws the real sets and the Real row's randomness, g_gen the generated
        # subset and its metrics; so for a given seed and label histogram every method is
        # compared against the very same real sets, whatever the size of its sample file
        g = torch.Generator().manual_seed(seed + r)
        g_gen = torch.Generator().manual_seed(GEN_STREAM + seed + r)
        pick = subsample(labels_all if conditional else None, total, n, g_gen)
        if conditional:
            counts = torch.bincount(labels_all[pick], minlength=C)
        else:
            # unconditional: real sets follow the train split's label distribution
            counts = torch.bincount(tr_y[torch.randint(0, len(tr_y), (n,), generator=g)], minlength=C)
        ref_idx = draw_matched(tr_y, counts, g, "train pool", notes)
        real_idx = draw_matched(te_y, counts, g, "test pool", notes)
        if rec_f is not None:  # the Real row's random draws, replayed on the reconstructed windows
            g_rec = torch.Generator()
            g_rec.set_state(g.get_state())
            rows_rec.append(
                _set_metrics(
                    rec_f[real_idx],
                    rec_l[real_idx],
                    te_y[real_idx] if conditional else None,
                    tr_f[ref_idx],
                    g_rec,
                    metric_opts,
                    matched=(te_y[real_idx], tr_y[ref_idx]),
                    style=(rec_style[real_idx], te_s[real_idx]) if styled else None,
                )
            )
        # the test set always has the reference's class counts; a labelled generated set too
        rows_real.append(
            _set_metrics(
                te_f[real_idx],
                te_l[real_idx],
                te_y[real_idx] if conditional else None,
                tr_f[ref_idx],
                g,
                metric_opts,
                matched=(te_y[real_idx], tr_y[ref_idx]),
                style=(te_style[real_idx], te_s[real_idx]) if styled else None,
            )
        )
        gl = labels_all[pick] if conditional else None
        rows_gen.append(
            _set_metrics(
                gen_f[pick],
                gen_l[pick],
                gl,
                tr_f[ref_idx],
                g_gen,
                metric_opts,
                matched=(gl, tr_y[ref_idx]) if conditional else None,
                style=(gen_style[pick], styles_all[pick]) if styled else None,
            )
        )
    summarise = lambda rows: {m: M.mean_interval([row[m] for row in rows]).as_dict() for m in metric_names}  # noqa: E731
    rows = {"Real": summarise(rows_real)}
    if rows_rec:
        rows["Reconstruction"] = summarise(rows_rec)
    rows[name] = summarise(rows_gen)
    extra = {"style_evaluator": style_ev.describe()} if styled else {}
    if plausibility:
        if log:
            log("[evaluate] plausibility of the real test windows" + (", their reconstruction" if reconstruct else ""))
        extra["plausibility"] = plausibility_rows(
            samples, test, train, name=name, reconstruct=reconstruct, feet=feet, foot_lock=foot_lock
        )
    return {
        **extra,
        "data": data,
        "evaluator": ev.describe(),
        "mode": "conditional" if conditional else "unconditional",
        "samples": str(samples.path) if samples.path else None,
        "num_samples": total,
        "n": n,
        "repeats": repeats,
        "seed": seed,
        "metrics": list(metric_names),
        "rows": rows,
        "notes": notes,
    }


evaluate_motions = evaluate_samples


# -------------------------------------------------------------------- output
def _fmt(mean: float, interval: float) -> str:
    digits = 4 if abs(mean) < 0.1 else 3 if abs(mean) < 100 else 1
    return f"{mean:.{digits}f} ± {interval:.{digits}f}"


def to_markdown(result: dict[str, Any]) -> str:
    """The result rows as a Markdown table (mean ± 95% interval)."""
    cols = result["metrics"]
    head = "| Method | " + " | ".join(TITLES.get(c, c) for c in cols) + " |"
    sep = "|---|" + "|".join("---" for _ in cols) + "|"
    lines = [head, sep]
    for row_name, row in result["rows"].items():
        lines.append(f"| {row_name} | " + " | ".join(_fmt(row[c]["mean"], row[c]["interval"]) for c in cols) + " |")
    cap = (
        f"\n{result['mode']} evaluation on {result['data']}: n = {result['n']} per set, R = {result['repeats']} "
        f"repeats, mean ± 1.96·std/√R; evaluator {result['evaluator'].get('name')} "
        f"({result['evaluator'].get('checksum')})."
    )
    if result.get("style_evaluator"):
        cap += (
            f" Style accuracy: style evaluator {result['style_evaluator'].get('name')} "
            f"({result['style_evaluator'].get('checksum')})."
        )
    notes = "".join(f"\n- note: {x}" for x in result.get("notes", []))
    plaus = "\n" + plausibility_markdown(result["plausibility"]) if result.get("plausibility") else ""
    return "\n".join(lines) + "\n" + cap + notes + "\n" + plaus


def write_result(
    result: dict[str, Any], json_path: Union[str, os.PathLike], md_path: Union[str, os.PathLike, None] = None
) -> list[Path]:
    """Write the result as JSON (and Markdown) atomically; returns the paths written."""
    written = []
    for path, text in (
        (json_path, json.dumps(result, indent=2) + "\n"),
        (md_path, to_markdown(result) if md_path else None),
    ):
        if path is None or text is None:
            continue
        written.append(atomic_write_text(path, text))
    return written
