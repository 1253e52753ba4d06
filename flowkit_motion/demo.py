"""DSDFM end to end on Bandai-Namco-2: train a run, sample every action, evaluate, render, export.

This is what ``flowkit-motion demo`` runs: the ``demo`` profile of the ``dsdfm-quality``
config (a config without a ``demo`` profile trains its ``cpu-quick`` one; both stages), then
every action sampled, the samples scored with the action-recognition metrics, a GIF grid
rendered, one BVH file per action written, and the shipped pretrained model's measured
numbers printed beside the demo's own. ``quick=True`` uses the config's ``tiny`` profile
instead: a seconds-scale smoke run whose motions are not meant to look good.

Example::

    from flowkit_motion.demo import run_demo
    summary = run_demo("flowkit-demo")          # about 10 minutes on 2 CPU cores
    print(summary["metrics"])
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from flowkit.fileio import atomic_write_json
from flowkit.outputs import check_output_folder
from flowkit_motion.data import MotionSamples, load_samples
from flowkit_motion.eval import evaluate_samples, load_evaluator, to_markdown, write_result
from flowkit_motion.method import rundir
from flowkit_motion.method.config import load_config, profiles_of
from flowkit_motion.method.packed import MODEL_CARD, resolve_pretrained
from flowkit_motion.method.pipeline import load
from flowkit_motion.method.train import train_run
from flowkit_motion.render import render_gif

# the pretrained model whose model-card numbers the demo prints beside its own
PRETRAINED_NAME = "bandai-namco-2"
DEFAULT_CONFIG = "dsdfm-quality"
# what a demo writes into its folder: an --out holding anything else is refused, with or
# without --overwrite / --resume, so a demo never writes into (or replaces files of) a
# folder it did not make
DEMO_ENTRIES = ("run", "samples.npz", "samples.gif", "bvh", "metrics.json", "metrics.md", "summary.json")


def _demo_entry(path: Path) -> bool:
    """An entry of a demo folder, or a temporary file / folder an interrupted write of one left."""
    name = path.name
    return name in DEMO_ENTRIES or any(name.startswith(f".{e}.") for e in DEMO_ENTRIES)


def run_demo(
    out: Path,
    *,
    quick: bool = False,
    config: str = DEFAULT_CONFIG,
    cond: Optional[str] = None,
    data_root: Optional[str] = None,
    n_per_action: Optional[int] = None,
    evaluate: bool = True,
    overrides: Optional[list[str]] = None,
    overwrite: bool = False,
    progress: Optional[bool] = None,
    repeats: int = 10,
    log: Callable[[str], None] = print,
    resume: bool = False,
    command: Optional[list[str]] = None,
) -> dict[str, Any]:
    """Run the demo into ``out``; returns the summary also written to ``out/summary.json``.

    Args:
        out: output folder (run folder ``out/run``, samples, GIF, BVH, metrics).
        quick: the config's ``tiny`` profile, 2 samples per action, metrics only if the
            evaluator is already cached.
        config / data_root / overrides: as for ``flowkit-motion train``.
        cond: condition factors of the drift (``"action"``, ``"action+style"``, ``"style"``,
            ``"none"``); None follows the config's ``data.cond`` (``"action+style"`` for
            ``dsdfm-quality``).
        n_per_action: samples per action (default 60, or 2 with ``quick``).
        evaluate: compute the metrics (FID, accuracy, diversity, ...) against the test split.
        repeats: metric repeats (95% intervals over them).
        overwrite: replace ``out/run`` if it exists.
        progress: progress bars (None: only when stderr is a terminal).
        log: where progress lines go.
        resume: continue an interrupted ``out/run`` from its checkpoints.
        command: the command line of this demo (printed as the resume command).
    """
    t_start = time.perf_counter()
    out = Path(out)
    cfg, profile = demo_config(config, quick=quick, cond=cond, data_root=data_root, overrides=overrides)
    n_per_action = n_per_action if n_per_action is not None else (2 if quick else 60)
    if n_per_action < 1:
        raise ValueError(f"--n-per-action must be >= 1, got {n_per_action}")
    check_output_folder(out, True, _demo_entry, "--out", "a demo's run, samples, BVH files, GIF and metrics")
    out.mkdir(parents=True, exist_ok=True)
    times: dict[str, float] = {}
    log(f"[demo] {config} ({profile} profile, cond={cfg['data']['cond']}) -> {out.resolve()}")

    t0 = time.perf_counter()
    run_dir = train_run(
        cfg,
        out / "run",
        progress=progress,
        overwrite=overwrite,
        resume=resume,
        log=lambda m: log(f"[demo] {m}"),
        command=command,
    )
    times["train_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    pipe = load(run_dir)
    n_actions = len(pipe.label_names) if pipe.conditional else 1
    n = n_per_action * n_actions
    samples = pipe.sample(n, seed=0, progress=sys.stderr.isatty() if progress is None else progress)
    samples_path = pipe.save(samples, out / "samples.npz")
    times["sample_s"] = time.perf_counter() - t0
    log(f"[demo] {n} motions sampled with {pipe.describe_sampler()} in {times['sample_s']:.1f} s -> {samples_path}")

    # one motion per action as BVH, and a grid GIF (one column per action)
    t0 = time.perf_counter()
    firsts = _first_of_each_label(samples.labels, n_actions)
    bvh_dir = out / "bvh"
    picked = _subset(samples, firsts)
    bvh_paths = pipe.write_bvh(picked, bvh_dir, overwrite=True)  # the demo folder is the demo's own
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
    meta = rundir.read_meta(run_dir)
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
    factors = cfg["data"]["cond"]
    pick = ([f"--label {pipe.label_names[0]}"] if "action" in factors else []) + (
        [f"--style {pipe.style_names[0]}"] if "style" in factors and pipe.style_names else []
    )
    log(
        " ".join(
            [f"[demo] sample more: flowkit-motion sample --run {run_dir} --n 100", *pick, f"--out {out / 'more.npz'}"]
        )
    )
    return summary


def demo_config(
    config: str = DEFAULT_CONFIG,
    *,
    quick: bool = False,
    cond: Optional[str] = None,
    data_root: Optional[str] = None,
    overrides: Optional[list[str]] = None,
) -> tuple[dict[str, Any], str]:
    """The resolved config the demo trains, and the name of its profile.

    Args:
        config: method config name or TOML path.
        quick: the config's ``tiny`` profile instead of its ``demo`` one (``cpu-quick``
            when it has no ``demo`` profile).
        cond: condition factors; None keeps the config's own ``data.cond``. ``"none"``
            also sets ``stage2.guidance`` to 1 unless ``overrides`` set it.
        data_root: folder holding the dataset (sets ``data.root``).
        overrides: ``"key.path=value"`` strings, applied after the profile.

    Returns:
        (config dict, profile name).

    Raises:
        ConfigError: unknown config, key or value.

    Example:
        >>> cfg, profile = demo_config("dsdfm-quality")
        >>> profile, cfg["data"]["cond"]
        ('demo', 'action+style')
        >>> demo_config("dsdfm-quality", cond="action")[0]["data"]["cond"]
        'action'
        >>> demo_config("dsdfm-quality", cond="none")[0]["stage2"]["guidance"]
        1.0
    """
    sets: list[str] = []
    if data_root is not None:
        sets.append(f"data.root={json.dumps(str(data_root))}")
    sets += list(overrides or [])
    profile = "tiny" if quick else ("demo" if "demo" in profiles_of(config) else "cpu-quick")
    if cond == "none" and not any(o.startswith("stage2.guidance=") for o in sets):
        sets.insert(0, "stage2.guidance=1.0")  # an unconditional drift has nothing to guide
    return load_config(config, profile=profile, overrides=sets, cond=cond), profile


def _first_of_each_label(labels: Any, n_actions: int, per_label: int = 1) -> list[int]:
    labels = np.asarray(labels)
    if labels.size and labels.max() < 0:
        return list(range(min(len(labels), max(n_actions, 4))))
    picked = []
    for c in range(n_actions):
        picked += [int(i) for i in np.nonzero(labels == c)[0][:per_label]]
    return picked


def _subset(samples: Any, index: list[int]) -> Any:
    return MotionSamples(
        positions=samples.positions[index],
        labels=samples.labels[index],
        label_names=list(samples.label_names),
        skeleton=samples.skeleton,
        fps=samples.fps,
    )


def _render_grid(samples: Any, index: list[int], path: Path, quick: bool) -> Optional[Path]:
    motions = [samples.positions[i] for i in index]
    titles = [samples.label_name(i) or f"sample {i}" for i in index]
    if quick:  # a handful of frames keeps the smoke run in seconds
        motions = [m[::10] for m in motions]
    result = render_gif(motions, samples.skeleton, path, titles=titles, fps=samples.fps if not quick else 2)
    return Path(result) if result is not None else path


def _evaluate(
    samples_path: Path, out: Path, cfg: dict, quick: bool, repeats: int, log: Callable[[str], None], pipe: Any = None
) -> dict[str, Any]:
    """The paper's metrics (:func:`flowkit_motion.eval.evaluate_samples`) of the demo's samples,
    with a Reconstruction row from ``pipe``'s VQ-VAE when given.

    ``quick`` runs have too few samples for FID/diversity (n >= 200 pairs): they report the
    evaluator's accuracy on them only, and only when the evaluator is already cached
    (training it takes minutes).
    """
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
        log(
            f"[demo] evaluator accuracy on the {len(samples)} samples: {acc:.3f}"
            f" (chance {1 / len(samples.label_names):.3f})"
        )
        return {"accuracy": acc, "n": len(samples)}
    recon = {} if pipe is None else dict(reconstruct=pipe.reconstruct, reconstruct_note=pipe.describe_reconstruction())
    result = evaluate_samples(
        samples,
        data,
        n=len(samples),
        repeats=repeats,
        name=cfg["method"]["name"],
        log=lambda m: log(f"[demo] {m}"),
        **recon,
    )
    write_result(result, out / "metrics.json", out / "metrics.md")
    log("[demo] metrics (mean ± 95% interval over repeats):\n" + to_markdown(result))
    return result


__all__ = ["DEFAULT_CONFIG", "PRETRAINED_NAME", "demo_config", "pretrained_comparison", "run_demo"]


_COMPARED = (
    ("fid", "FID"),
    ("accuracy", "Accuracy"),
    ("diversity", "Diversity"),
    ("multimodality", "Multimod."),
    ("style_accuracy", "Style acc."),
)
# plausibility columns (flowkit_motion.eval.plausibility.METRICS) beside them
_COMPARED_PLAUSIBILITY = (
    ("jerk", "Jerk m/s³"),
    ("root_jerk", "Root jerk xz"),
    ("skating", "Skating"),
    ("contact_moving", "Standing foot moving"),
    ("bone_std", "Bone std mm"),
)


def pretrained_comparison(metrics: dict[str, Any], row: str, name: str = PRETRAINED_NAME) -> str:
    """The demo's metrics beside those in the shipped pretrained model's card, as Markdown.

    Args:
        metrics: the demo's ``evaluate_samples`` result.
        row: the demo's row name in ``metrics["rows"]``.
        name: the shipped pretrained model (or its folder).

    Returns:
        A table with the demo's row, the pretrained model's generated row and its Real and
        Reconstruction rows (the paper's metrics, then the plausibility measures where the
        card and the demo have them), or "" when no such model ships or its card has no metrics.

    Example:
        >>> pretrained_comparison({"rows": {}}, "dsdfm", name="no-such-model")
        ''
    """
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
    how = ", ".join(
        [sampler.get("name", "?")]
        + [f"{k} {v}" for k, v in sampler.items() if k != "name"]
        + [f"guidance {rec.get('guidance', 1.0):g}"]
    )
    plaus = ((card["metrics"].get("plausibility") or {}).get("rows")) or {}
    mine = (metrics.get("plausibility") or {}).get("rows") or {}
    columns = _COMPARED + (_COMPARED_PLAUSIBILITY if plaus or mine else ())
    lines = [
        f"[demo] this demo beside the shipped pretrained model {card.get('name', name)!r} "
        f"(its model card: {how}; n = {card['metrics'].get('n')}, R = {card['metrics'].get('repeats')}):",
        "| set | " + " | ".join(label for _, label in columns) + " |",
        "| --- |" + " --- |" * len(columns),
    ]
    for title, values, p in (
        (f"this demo ({row})", metrics["rows"][row], mine.get(row, {})),
        (f"pretrained {card.get('name', name)}", rows[generated[0]], plaus.get(generated[0], {})),
        ("Real (pretrained card)", rows.get("Real", {}), plaus.get("Real", {})),
        ("Reconstruction (pretrained card)", rows.get("Reconstruction", {}), plaus.get("Reconstruction", {})),
    ):
        values = {**values, **{m: e for m, e in p.items() if e.get("mean") is not None and m not in values}}
        cells = [f"{values[m]['mean']:.3f}" if m in values else "-" for m, _ in columns]
        lines.append(f"| {title} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
