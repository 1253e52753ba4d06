"""``python benchmarks/run_ablation.py``: the DSDFM comparisons and ablations, resumable.

Flow: load the training clips once (stratified subset for ``tiny``), load the evaluator
once, then for each selected row (``--only``): make sure its training exists (stage 1 is
trained once in the base ``dsdfm`` run; every other method reuses it), skip the row if its
state file exists with the same hash, otherwise measure it and write the state file
atomically. At the end (also after an interruption) the tables, JSON and plots are
rewritten from every finished row of the profile.

Outputs under ``--out`` (default ``out/ablation``)::

    rows/<row id>-<hash>.json   one finished row each (the resume state)
    runs/<training>-<hash>/     the stage-2 run folders (stage 1 in runs/dsdfm-*)
    results-<profile>.json      all finished rows of the profile + ratios
    tables-<profile>.md         the Markdown tables
    plots-<profile>/*.png       FID vs steps, FID vs inference seconds, diversity vs eta,
                                FID vs stage-2 training seconds

Example:
    >>> from flowkit_motion.ablation.runner import main
    >>> main(["--profile", "tiny", "--list"])   # doctest: +SKIP
"""

from __future__ import annotations

import argparse
import shlex
import signal
import sys
import time
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import torch

from flowkit.cli_errors import guarded, signals_raise
from flowkit.devices import add_device_argument, resolve_device
from flowkit.progress import track
from flowkit_motion.ablation.measure import Trainings, measure_curve, measure_row, plan_digest, stratified_subset
from flowkit_motion.ablation.plots import write_plots
from flowkit_motion.ablation.report import tables_markdown
from flowkit_motion.ablation.spec import DEFAULT_SAMPLERS, SCALES, TTQ_GROUP, build_plan, select_rows
from flowkit_motion.ablation.state import RowStore, atomic_write_json, atomic_write_text, git_commit, provenance
from flowkit_motion.eval import load_evaluator
from flowkit_motion.method.config import load_config
from flowkit_motion.method.pipeline import load
from flowkit_motion.method.rundir import read_run_config
from flowkit_motion.method.stage2 import sampler_for
from flowkit_motion.method.train import load_clips


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="run_ablation.py",
        description="DSDFM vs VPSDE/VESDE and the paper's open ablations on Bandai-Namco-2 (one shared latent space).",
    )
    p.add_argument(
        "--scale",
        "--profile",
        dest="scale",
        default="cpu-quick",
        choices=sorted(SCALES),
        help="tiny (test, seconds), cpu-quick (2 CPU cores, <= 60 min idle), paper (GPU); "
        "--profile is the older spelling",
    )
    p.add_argument("--out", default="out/ablation", help="output folder (default out/ablation)")
    p.add_argument(
        "--only",
        default=None,
        help="comma-separated row ids, groups (table3, cond, uncond, coupler, lambda, eta, steps, latent, "
        "time-to-quality) or glob patterns (e.g. 't3-*-s100,eta')",
    )
    p.add_argument(
        "--samplers",
        default=",".join(DEFAULT_SAMPLERS),
        help="samplers of the steps ablation, any installed name incl. plug-ins (default divsde,euler)",
    )
    add_device_argument(p, what="training and sampling")
    p.add_argument("--list", action="store_true", help="print the row ids (and their trainings) and exit")
    p.add_argument(
        "--no-progress",
        dest="progress",
        action="store_const",
        const=False,
        default=None,
        help="no progress bars (default: bars only when stderr is a terminal)",
    )
    p.add_argument(
        "--progress",
        dest="progress",
        action="store_const",
        const=True,
        help="progress bars even when stderr is not a terminal",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="accepted for symmetry with 'flowkit-motion train': finished rows and interrupted "
        "trainings always continue",
    )
    p.add_argument("--debug", action="store_true", help="print the traceback of a failure (also FLOWKIT_DEBUG=1)")
    p.add_argument("--force", action="store_true", help="recompute the selected rows even if finished")
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch CPU threads (default: torch's choice); 1 avoids spin-waiting on a shared machine",
    )
    return p


def run_ablation(
    scale: str,
    out: Path,
    only: Optional[str] = None,
    samplers: Sequence[str] = DEFAULT_SAMPLERS,
    device: str = "auto",
    progress: Optional[bool] = True,
    force: bool = False,
    log: Callable[[str], None] = print,
    command: Optional[list[str]] = None,
) -> dict[str, Any]:
    """Run (or resume) the selected rows and rewrite the report.

    ``command`` (the command line that reruns this ablation) is what an interrupted
    training prints as its resume command.

    Args:
        scale: key of :data:`flowkit_motion.ablation.spec.SCALES`.
        out: output folder.
        only: ``--only`` selection (None: every row).
        samplers: samplers of the steps ablation (unknown names raise ValueError).
        device: "auto", "cpu", "cuda" (see :func:`flowkit.devices.resolve_device`).
        progress: progress bars per stage (None: on a terminal); progress lines where
            stdout is not a terminal unless False.
        force: recompute finished rows.
        log: message sink.

    Returns:
        ``{"computed": [ids], "skipped": [ids], "reused": [ids], "files": [paths], "ratios": {...}}``.

    Raises:
        ValueError: unknown sampler, ``--only`` matching nothing, an unknown or unavailable device.
    """
    profile = SCALES[scale]
    trainings, rows = build_plan(profile, samplers)
    chosen = select_rows(rows, only)
    dev = str(resolve_device(device))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    store = RowStore(out)
    commit = git_commit()

    clips = load_clips(load_config("dsdfm", profile=profile.config_profile))
    if profile.clips_per_label is not None:
        clips = stratified_subset(clips, profile.clips_per_label, profile.seed)
    trainer = Trainings(out, profile, clips, dev, progress, log, command=command)
    digests = {r.id: plan_digest(r, trainer.digest(trainings[r.training]), profile) for r in rows}
    todo = [r for r in chosen if force or store.get(r.id, digests[r.id]) is None]
    skipped = [r.id for r in chosen if r not in todo]
    for rid in skipped:
        log(f"[skip] {rid}: finished ({store.path(rid, digests[rid]).name})")
    computed, reused = [], []
    evaluator = None
    pipes: dict[str, Any] = {}
    try:
        for row in track(todo, "ablation rows", unit="row", progress=progress):
            digest = digests[row.id]
            curve = row.group == TTQ_GROUP  # its own timed training: never the same as another row
            same = (
                None
                if force or curve
                else (
                    store.find_same_measurement(digest)
                    or _same_resolved(store, trainer, trainings[row.training], row, profile.name)
                )
            )
            if same is not None:  # e.g. coupler-exact_ot is the same measurement as cond-dsdfm
                store.put(
                    {
                        **same,
                        "id": row.id,
                        "group": row.group,
                        "label": row.label,
                        "params": row.params,
                        "hash": digest,
                        "reused_from": same["id"],
                    }
                )
                reused.append(row.id)
                log(f"[reuse] {row.id}: same measurement as {same['id']}")
                continue
            t0 = time.perf_counter()
            run_dir = trainer.ensure(trainings[row.training])
            if evaluator is None:
                evaluator = load_evaluator(load_config("dsdfm")["data"]["name"], log=log)
            if row.training not in pipes:
                pipes = {row.training: load(run_dir, device=dev)}  # keep one loaded model at a time
            pipe = pipes[row.training]
            log(f"[row] {row.id}: {row.training} with {pipe.describe_sampler(row.sampler or None)}")
            if curve:
                result = measure_curve(pipe, row, profile, evaluator, log=log)
            else:
                result = measure_row(pipe, row, profile, evaluator, progress=progress)
            record = {
                "id": row.id,
                "group": row.group,
                "label": row.label,
                "params": row.params,
                "hash": digest,
                "training": row.training,
                "run_dir": str(run_dir),
                **result,
                "provenance": provenance(pipe.device, profile.seed, profile.name, commit),
                "wall_s": time.perf_counter() - t0,
            }
            store.put(record)
            computed.append(row.id)
            if curve:
                log(
                    f"[done] {row.id}: {len(result['curve'])} snapshots, final FID {result['final_fid']:.3f} "
                    f"(n {profile.ttq_n}), {record['wall_s']:.0f} s"
                )
            else:
                fid = result["metrics"]["fid"]["mean"]
                log(
                    f"[done] {row.id}: FID {fid:.3f}, {result['timing']['inference_s']:.3f} s/batch, "
                    f"{record['wall_s']:.0f} s"
                )
    finally:
        files = write_report(out, scale, digests, [r.id for r in rows])
    return {
        "computed": computed,
        "skipped": skipped,
        "reused": reused,
        "files": files["files"],
        "ratios": files["ratios"],
    }


def _same_resolved(store: RowStore, trainer: Trainings, training: Any, row: Any, profile: str) -> Optional[dict]:
    """A finished row of the same trained run whose RESOLVED sampler and snap equal this row's.

    ``cond-vpsde`` (the config's sampler) and ``t3-vpsde-s100`` (``vp_sde``, 100 steps) are
    one measurement although their overrides differ; only a trained run's config can tell
    (VE-SDE's sigma_max is resolved at training), so untrained runs never match.
    """
    if not trainer.is_complete(training):
        return None
    folder = trainer.folder(training)
    cfg = read_run_config(folder)
    _, section = sampler_for(cfg, row.sampler or None)
    snap = cfg["stage2"]["snap_to_codebook"] if row.snap is None else row.snap
    for r in store.all():
        if (
            r.get("run_dir") == str(folder)
            and r.get("sampler") == section
            and r.get("snap") == snap
            and r.get("provenance", {}).get("profile") == profile
            and (not row.displacement or r.get("displacement"))
        ):
            return r
    return None


def write_report(out: Path, scale: str, digests: dict[str, str], order: Sequence[str]) -> dict[str, Any]:
    """Rewrite results/tables/plots of ``scale`` from the finished rows on disk.

    Only a row whose state file carries its CURRENT measurement hash (``digests``: row id ->
    hash) is reported; rows measured on older trainings or code (another VQ-VAE, an older
    ``MEASURE_VERSION``) are listed as ``stale`` and left out, so one table never mixes
    latent spaces.
    """
    profile = SCALES[scale]
    latest: dict[str, dict[str, Any]] = {}
    stale: set[str] = set()
    for r in RowStore(out).all():
        if r.get("provenance", {}).get("profile") != scale or r["id"] not in digests:
            continue
        if r.get("hash") == digests[r["id"]]:
            latest[r["id"]] = r
        else:
            stale.add(r["id"])
    rank = {rid: i for i, rid in enumerate(order)}
    rows = sorted(latest.values(), key=lambda r: rank[r["id"]])
    missing = [rid for rid in order if rid not in latest]
    stale_ids = [rid for rid in order if rid in stale and rid not in latest]
    md, ratio_values = tables_markdown(
        rows, {"profile": scale, "description": profile.description, "missing": missing, "stale": stale_ids}
    )
    files = [
        atomic_write_text(out / f"tables-{scale}.md", md),
        atomic_write_json(
            out / f"results-{scale}.json",
            {
                "profile": profile.to_dict(),
                "ratios": ratio_values,
                "missing": missing,
                "stale": stale_ids,
                "rows": rows,
            },
        ),
    ]
    files += write_plots(rows, out / f"plots-{scale}")
    return {"files": [str(f) for f in files], "ratios": ratio_values}


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Command-line entry; returns the exit code (2 for bad arguments, with the reason on stderr)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser().parse_args(argv)
    script = sys.argv[0] if sys.argv and sys.argv[0].endswith(".py") else "benchmarks/run_ablation.py"
    args.command = [sys.executable, script, *argv]
    return guarded("run_ablation.py", lambda: _interruptible(args), debug=args.debug)


def _interruptible(args: argparse.Namespace) -> int:

    def message(signum: int) -> str:
        return f"{signal.Signals(signum).name}: finished rows are kept; continue with: {shlex.join(args.command)}"

    with signals_raise(message):
        return _main(args)


def _main(args: argparse.Namespace) -> int:
    samplers = [s for s in args.samplers.split(",")]
    if args.threads is not None:
        if args.threads < 1:
            raise ValueError(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    if args.list:
        trainings, rows = build_plan(SCALES[args.scale], samplers)
        for r in select_rows(rows, args.only):
            print(f"{r.id:28s} {r.group:8s} training={r.training:18s} sampler={r.sampler or '(config)'}")
        return 0
    progress = args.progress  # None: bars on a terminal, lines where stdout is none
    summary = run_ablation(
        args.scale,
        Path(args.out),
        args.only,
        samplers,
        args.device,
        progress=progress,
        force=args.force,
        command=args.command,
    )
    print(
        f"computed {len(summary['computed'])}, reused {len(summary['reused'])}, skipped {len(summary['skipped'])} rows"
    )
    for f in summary["files"]:
        print(f"wrote {f}")
    return 0


__all__ = ["main", "parser", "run_ablation", "write_report"]
