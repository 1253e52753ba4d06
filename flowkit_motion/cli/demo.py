"""``flowkit-motion demo``: DSDFM end to end on Bandai-Namco-2 in minutes on a laptop CPU.

Trains the ``demo`` profile of the ``dsdfm-quality`` config (both stages; a config without
a ``demo`` profile trains its ``cpu-quick`` one), samples every action, evaluates the
samples with the action-recognition metrics, renders a GIF grid and writes BVH files,
printing where everything is, and prints the shipped pretrained model's measured numbers
beside the demo's own. ``--quick`` is a seconds-scale smoke run (tiny models, few steps;
its motions are not meant to look good).

Example::

    flowkit-motion demo --out flowkit-demo
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Callable, Optional

from flowkit.fileio import atomic_write_json

# A seconds-scale run for tests and smoke checks: the "tiny" profile plus a stage 1 that
# stops after a handful of steps. Kept here (not in dsdfm.toml) because it is a property
# of the demo, not of the method.
QUICK_OVERRIDES: list[str] = []
# the pretrained model whose model-card numbers the demo prints beside its own
PRETRAINED_NAME = "bandai-namco-2"
DEFAULT_CONFIG = "dsdfm-quality"

def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo",
        help="train DSDFM (demo profile) on Bandai-Namco-2, sample, evaluate, render (about 10 min on 2 cores)",
        description="Train the demo profile of DSDFM on Bandai-Namco-2, sample every action, evaluate, render a "
        "GIF grid and write BVH files; prints the shipped pretrained model's numbers beside the demo's.",
    )
    p.add_argument("--out", default="flowkit-demo", help="output folder (default: ./flowkit-demo)")
    p.add_argument("--quick", action="store_true", help="seconds-scale smoke run (tiny models; for tests)")
    p.add_argument("--config", default=DEFAULT_CONFIG,
                   help=f"method config (default: {DEFAULT_CONFIG}; its demo profile, else cpu-quick)")
    p.add_argument("--cond", choices=["action", "none"], default="action", help="action-conditional (default) or not")
    p.add_argument("--data-root", default=None, help="folder holding the dataset (default: the loader's)")
    p.add_argument("--n-per-action", type=int, default=None, help="samples per action (default 60; 2 with --quick)")
    p.add_argument("--no-eval", action="store_true", help="skip the metrics")
    p.add_argument("--repeats", type=int, default=10, help="metric repeats for the 95%% intervals (default 10)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="config override (repeatable)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing demo run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    summary = run_demo(
        Path(args.out), quick=args.quick, config=args.config, cond=args.cond, data_root=args.data_root,
        n_per_action=args.n_per_action, evaluate=not args.no_eval, overrides=args.overrides,
        overwrite=args.overwrite, progress=not args.no_progress, repeats=args.repeats,
    )
    return 0 if summary.get("ok") else 1


def run_demo(
    out: Path,
    *,
    quick: bool = False,
    config: str = DEFAULT_CONFIG,
    cond: str = "action",
    data_root: Optional[str] = None,
    n_per_action: Optional[int] = None,
    evaluate: bool = True,
    overrides: Optional[list[str]] = None,
    overwrite: bool = False,
    progress: bool = True,
    repeats: int = 10,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run the demo into ``out``; returns the summary also written to ``out/summary.json``.

    Args:
        out: output folder (run folder ``out/run``, samples, GIF, BVH, metrics).
        quick: tiny profile, a few training steps, 2 samples per action, metrics only if
            the evaluator is already cached. Otherwise the config's ``demo`` profile
            (``cpu-quick`` for a config without one).
        config / cond / data_root / overrides: as for ``flowkit-motion train``.
        n_per_action: samples per action (default 60, or 2 with ``quick``).
        evaluate: compute the metrics (FID, accuracy, diversity, ...) against the test split.
        repeats: metric repeats (95% intervals over them).
        overwrite: replace ``out/run`` if it exists.
        progress: progress bars.
        log: where progress lines go.
    """
    import json as _json

    from flowkit_motion.config import load_config, profiles_of
    from flowkit_motion.pipeline import load
    from flowkit_motion.run import train_run

    t_start = time.perf_counter()
    out = Path(out)
    sets = list(QUICK_OVERRIDES if quick else [])
    if data_root is not None:
        sets.insert(0, f"data.root={_json.dumps(str(data_root))}")
    sets += list(overrides or [])
    profile = "tiny" if quick else ("demo" if "demo" in profiles_of(config) else "cpu-quick")
    cfg = load_config(config, profile=profile, overrides=sets, cond=cond)
    n_per_action = n_per_action if n_per_action is not None else (2 if quick else 60)
    if n_per_action < 1:
        raise ValueError(f"--n-per-action must be >= 1, got {n_per_action}")
    out.mkdir(parents=True, exist_ok=True)
    times: dict[str, float] = {}
    log(f"[demo] {config} ({profile} profile, cond={cond}) -> {out.resolve()}")

    t0 = time.perf_counter()
    run_dir = train_run(cfg, out / "run", progress=progress, overwrite=overwrite, log=lambda m: log(f"[demo] {m}"))
    times["train_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    pipe = load(run_dir)
    n_actions = len(pipe.label_names) if pipe.conditional else 1
    n = n_per_action * n_actions
    samples = pipe.sample(n, seed=0, progress=progress)
    samples_path = pipe.save(samples, out / "samples.npz")
    times["sample_s"] = time.perf_counter() - t0
    log(f"[demo] {n} motions sampled with {pipe.describe_sampler()} in {times['sample_s']:.1f} s -> {samples_path}")

    # one motion per action as BVH, and a grid GIF (one column per action)
    t0 = time.perf_counter()
    firsts = _first_of_each_label(samples.labels, n_actions)
    bvh_dir = out / "bvh"
    picked = _subset(samples, firsts)
    bvh_paths = pipe.write_bvh(picked, bvh_dir)
    gif_path = _render_grid(samples, firsts, out / "samples.gif", quick)
    times["render_s"] = time.perf_counter() - t0
    log(f"[demo] {len(bvh_paths)} BVH files -> {bvh_dir}")
    log(f"[demo] GIF grid -> {gif_path}" if gif_path else "[demo] GIF grid skipped (flowkit_motion.render unavailable)")

    metrics: dict[str, Any] = {}
    if evaluate:
        t0 = time.perf_counter()
        metrics = _evaluate(samples_path, out, cfg, quick, repeats, log, pipe)
        times["eval_s"] = time.perf_counter() - t0
        if metrics and not quick:
            log(f"[demo] metrics -> {out / 'metrics.md'} and {out / 'metrics.json'}")
            table = pretrained_comparison(metrics, cfg["method"]["name"])
            if table:
                log(table)
    times["total_s"] = time.perf_counter() - t_start
    meta = json.loads((run_dir / "meta.json").read_text())
    summary = {
        "ok": True,
        "out": str(out.resolve()),
        "run": str(Path(run_dir).resolve()),
        "samples": str(samples_path),
        "gif": str(gif_path) if gif_path else None,
        "bvh": [str(p) for p in bvh_paths],
        "metrics": metrics,
        "times": {k: round(v, 1) for k, v in times.items()},
        "run_times": meta.get("times", {}),
        "stage1": meta.get("stage1", {}),
        "stage2": meta.get("stage2", {}),
        "profile": profile,
    }
    atomic_write_json(out / "summary.json", summary)
    log(f"[demo] done in {times['total_s']:.0f} s. Summary: {out / 'summary.json'}")
    log(f"[demo] sample more: flowkit-motion sample --run {run_dir} --n 100 --label {pipe.label_names[0]} "
        f"--out {out / 'more.npz'}" if pipe.conditional else
        f"[demo] sample more: flowkit-motion sample --run {run_dir} --n 100 --out {out / 'more.npz'}")
    return summary


COMPARED = (("fid", "FID"), ("accuracy", "Accuracy"), ("diversity", "Diversity"),
            ("multimodality", "Multimod."), ("style_accuracy", "Style acc."))


def pretrained_comparison(metrics: dict[str, Any], row: str, name: str = PRETRAINED_NAME) -> str:
    """The demo's metrics beside those in the shipped pretrained model's card, as Markdown.

    Args:
        metrics: the demo's ``evaluate_samples`` result.
        row: the demo's row name in ``metrics["rows"]``.
        name: the shipped pretrained model (or its folder).

    Returns:
        A table with the demo's row, the pretrained model's generated row and its Real and
        Reconstruction rows, or "" when no such model ships or its card has no metrics.

    Example:
        >>> pretrained_comparison({"rows": {}}, "dsdfm", name="no-such-model")
        ''
    """
    from flowkit_motion.pretrained import MODEL_CARD, resolve_pretrained

    try:
        card = json.loads((resolve_pretrained(name) / MODEL_CARD).read_text())
    except ValueError:
        return ""
    rows = (card.get("metrics") or {}).get("rows") or {}
    generated = [k for k in rows if k not in ("Real", "Reconstruction")]
    if not generated or row not in metrics.get("rows", {}):
        return ""
    rec = card.get("recommended_sampling", {})
    sampler = rec.get("sampler", {})
    how = ", ".join([sampler.get("name", "?")] + [f"{k} {v}" for k, v in sampler.items() if k != "name"]
                    + [f"guidance {rec.get('guidance', 1.0):g}"])
    lines = [f"[demo] this demo beside the shipped pretrained model {card.get('name', name)!r} "
             f"(its model card: {how}; n = {card['metrics'].get('n')}, R = {card['metrics'].get('repeats')}):",
             "| set | " + " | ".join(label for _, label in COMPARED) + " |",
             "| --- |" + " --- |" * len(COMPARED)]
    for title, values in ((f"this demo ({row})", metrics["rows"][row]),
                          (f"pretrained {card.get('name', name)}", rows[generated[0]]),
                          ("Real (pretrained card)", rows.get("Real", {})),
                          ("Reconstruction (pretrained card)", rows.get("Reconstruction", {}))):
        cells = [f"{values[m]['mean']:.3f}" if m in values else "-" for m, _ in COMPARED]
        lines.append(f"| {title} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _first_of_each_label(labels: Any, n_actions: int, per_label: int = 1) -> list[int]:
    import numpy as np

    labels = np.asarray(labels)
    if labels.size and labels.max() < 0:
        return list(range(min(len(labels), max(n_actions, 4))))
    picked = []
    for c in range(n_actions):
        picked += [int(i) for i in np.nonzero(labels == c)[0][:per_label]]
    return picked


def _subset(samples: Any, index: list[int]) -> Any:
    from flowkit_motion.data import MotionSamples

    return MotionSamples(positions=samples.positions[index], labels=samples.labels[index],
                         label_names=list(samples.label_names), skeleton=samples.skeleton, fps=samples.fps)


def _render_grid(samples: Any, index: list[int], path: Path, quick: bool) -> Optional[Path]:
    try:
        from flowkit_motion.render import render_gif
    except ImportError:
        return None
    motions = [samples.positions[i] for i in index]
    titles = [samples.label_name(i) or f"sample {i}" for i in index]
    if quick:  # a handful of frames keeps the smoke run in seconds
        motions = [m[::10] for m in motions]
    result = render_gif(motions, samples.skeleton, path, titles=titles, fps=samples.fps if not quick else 2)
    return Path(result) if result is not None else path


def _evaluate(samples_path: Path, out: Path, cfg: dict, quick: bool, repeats: int,
              log: Callable[[str], None], pipe: Any = None) -> dict[str, Any]:
    """The paper's metrics (``evaluate_samples``) of the demo's samples, with a Reconstruction
    row from ``pipe``'s VQ-VAE when given.

    ``quick`` runs have too few samples for FID/diversity (n >= 200 pairs): they report the
    evaluator's accuracy on them only, and only when the evaluator is already cached
    (training it takes minutes).
    """
    import numpy as np

    from flowkit_motion.data import load_samples
    from flowkit_motion.eval import evaluate_samples, load_evaluator, to_markdown, write_result

    data = cfg["data"]["name"]
    samples = load_samples(samples_path)
    if quick:
        try:
            ev = load_evaluator(data, train_if_missing=False, log=None)
        except FileNotFoundError:
            log("[demo] metrics skipped (--quick and no cached evaluator)")
            return {}
        if (samples.labels < 0).any():
            return {}
        pred = ev.logits(samples.positions).argmax(1).numpy()
        acc = float(np.mean(pred == samples.labels))
        log(f"[demo] evaluator accuracy on the {len(samples)} samples: {acc:.3f} (chance {1 / len(samples.label_names):.3f})")
        return {"accuracy": acc, "n": len(samples)}
    recon = {} if pipe is None else dict(reconstruct=pipe.reconstruct, reconstruct_note=pipe.describe_reconstruction())
    result = evaluate_samples(samples, data, n=len(samples), repeats=repeats, name=cfg["method"]["name"],
                              log=lambda m: log(f"[demo] {m}"), **recon)
    write_result(result, out / "metrics.json", out / "metrics.md")
    log("[demo] metrics (mean ± 95% interval over repeats):\n" + to_markdown(result))
    return result
