"""Plots (PNG) of finished ablation rows: FID against steps, time, eta and training seconds."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

from flowkit.fileio import atomic_path
from flowkit_motion.ablation.report import group_rows, row_mean, row_metric, rows_by_id, ttq_thresholds


def write_plots(rows: Sequence[Mapping[str, Any]], folder: Path) -> list[Path]:
    """fid_vs_steps.png, fid_vs_time.png, diversity_vs_eta.png, fid_vs_train_seconds.png (those with data); returns
    the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []

    def save(fig: Any, name: str) -> None:
        path = folder / name
        try:
            with atomic_path(path) as tmp:
                fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
        finally:
            plt.close(fig)
        written.append(path)

    def series(group: str, key: str) -> dict[str, list[Mapping[str, Any]]]:
        out: dict[str, list[Mapping[str, Any]]] = {}
        for r in group_rows(rows, group):
            if r["params"].get("steps") is not None:
                out.setdefault(f"{r['params'][key]} ({group})", []).append(r)
        return {k: sorted(v, key=lambda r: r["params"]["steps"]) for k, v in out.items()}

    curves = {**series("table3", "method"), **series("steps", "sampler")}
    if curves:
        fig, ax = plt.subplots(figsize=(6, 4))
        for name, rs in curves.items():
            xs = [r["params"]["steps"] for r in rs]
            ys = [row_mean(r, "fid") for r in rs]
            es = [row_metric(r, "fid")["interval"] for r in rs]
            ax.errorbar(xs, ys, yerr=es, marker="o", capsize=3, label=name)
        ax.set_xscale("log")
        ax.set_xlabel("sampler steps")
        ax.set_ylabel("FID (Bandai-Namco-2 evaluator)")
        ax.set_title("FID vs steps")
        ax.legend(fontsize=7)
        save(fig, "fid_vs_steps.png")
        fig, ax = plt.subplots(figsize=(6, 4))
        for name, rs in curves.items():
            xs = [r["timing"]["inference_s"] for r in rs]
            ys = [row_mean(r, "fid") for r in rs]
            ax.plot(xs, ys, marker="o", label=name)
            for r, x, y in zip(rs, xs, ys):
                ax.annotate(str(r["params"]["steps"]), (x, y), fontsize=6)
        one = rows_by_id(rows).get("cond-derode1")
        if one:
            ax.plot(
                [one["timing"]["inference_s"]], [row_mean(one, "fid")], marker="*", ms=12, ls="", label="DerODE 1 step"
            )
        ax.set_xscale("log")
        ax.set_xlabel(f"inference seconds per batch of {next(iter(curves.values()))[0]['timing']['batch']}")
        ax.set_ylabel("FID")
        ax.set_title("FID vs inference time")
        ax.legend(fontsize=7)
        save(fig, "fid_vs_time.png")
    eta = sorted(group_rows(rows, "eta"), key=lambda r: r["params"]["eta"])
    if eta:
        fig, ax = plt.subplots(figsize=(6, 4))
        xs = [r["params"]["eta"] for r in eta]
        for m, style in (("diversity", "o-"), ("multimodality", "s-")):
            if row_metric(eta[0], m):
                ax.errorbar(
                    xs,
                    [row_mean(r, m) for r in eta],
                    yerr=[row_metric(r, m)["interval"] for r in eta],
                    fmt=style,
                    capsize=3,
                    label=f"{m} (generated)",
                )
                real = eta[0].get("real", {}).get(m)
                if real:
                    ax.axhline(real["mean"], ls="--", lw=1, color="gray")
        ax.set_xlabel("DivSDE eta (100 steps)")
        ax.set_ylabel("diversity / multimodality (dashed: real)")
        ax2 = ax.twinx()
        ax2.plot(xs, [r["displacement"]["latent_std"] for r in eta], "k^:", label="latent displacement std")
        ax2.set_ylabel("std(DivSDE - DerODE 1 step), latent")
        ax.legend(fontsize=7, loc="upper left")
        ax2.legend(fontsize=7, loc="lower right")
        ax.set_title("Diversity vs eta")
        save(fig, "diversity_vs_eta.png")
    ttq = group_rows(rows, "time-to-quality")
    if ttq:
        fig, ax = plt.subplots(figsize=(6, 4))
        for r in ttq:
            ax.plot(
                [p["train_s"] for p in r["curve"]],
                [p["fid"] for p in r["curve"]],
                marker="o",
                ms=3,
                label=f"{r['label']} ({r['sampler']['name']})",
            )
        for (name, v), style in zip(ttq_thresholds(ttq), ("--", ":")):
            ax.axhline(v, ls=style, lw=1, color="gray", label=name)
        ax.set_yscale("log")
        ax.set_xlabel("stage-2 training seconds (trainer clock, snapshots and FID excluded)")
        ax.set_ylabel(f"FID (n = {ttq[0]['eval']['n']}, Bandai-Namco-2 evaluator)")
        ax.set_title("FID vs training time")
        ax.legend(fontsize=7)
        save(fig, "fid_vs_train_seconds.png")
    return written


__all__ = ["write_plots"]
