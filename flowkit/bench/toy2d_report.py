"""What the 2-D toy benchmark (:mod:`flowkit.bench.toy2d`) writes: results.json, results.md, trajectory PNGs.

Example:
    >>> print(summary_lines([], ["euler-1"])[0])
    Mean ± std over seeds:
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import torch

from flowkit.fileio import atomic_path, atomic_write_text


def write_report(
    config: dict[str, Any], floors: dict[str, float], notes: list[str], rows: list[dict[str, Any]], out_dir: Path
) -> None:
    """``results.json`` and ``results.md`` of a run (``config``: the run's Config as a dict)."""
    report = {"config": config, "w2_floor": floors, "notes": notes, "rows": rows}
    atomic_write_text(out_dir / "results.json", json.dumps(report, indent=2))
    atomic_write_text(out_dir / "results.md", markdown(report))


def markdown(report: dict[str, Any]) -> str:
    """The Markdown table of a report."""
    rows = report["rows"]
    labels: list[str] = []
    for row in rows:
        for label in row["samplers"]:
            if label not in labels:
                labels.append(label)
    cfg = report["config"]
    lines = [
        "# flowkit 2-D toy benchmark",
        "",
        f"steps {cfg['steps']}, batch {cfg['batch']}, Adam lr {cfg['lr']},"
        f" MLP hidden {cfg['hidden']} depth {cfg['depth']}, "
        f"seeds {cfg['seed']}..{cfg['seed'] + cfg['seeds'] - 1}, {cfg['threads']} thread(s);"
        f" W2 exact on {cfg['n_eval']} held-out points.",
        "W2 floor (two independent target sets): " + ", ".join(f"{t} {v:.3f}" for t, v in report["w2_floor"].items()),
        "",
    ]
    header = (
        ["task", "method", "seed", "coupler", "λ_cl", "pair gap"]
        + [f"W2 {l}" for l in labels]
        + ["NFE dopri5", "straightness", "train s", "train CPU s"]
    )
    lines.append("| " + " | ".join(header) + " |")
    lines.append("|" + "---|" * len(header))
    for row in rows:
        gap = row.get("pair_gap")
        cells = [
            row["task"],
            row["method"],
            str(row["seed"]),
            row["coupler"],
            f"{row['lambda_cl']:g}",
            "n/a" if gap is None else f"{100 * gap:.2f}%",
        ]
        for label in labels:
            entry = row["samplers"].get(label)
            cells.append("n/a" if entry is None else f"{entry['w2']:.3f}")
        dopri = row["samplers"].get("dopri5")
        cells += [
            str(dopri["nfe"]) if dopri else "n/a",
            f"{row['straightness']:.4f}",
            f"{row['train_s']:.1f}",
            f"{row['train_cpu_s']:.1f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    if cfg["seeds"] > 1:
        lines += summary_lines(rows, labels)
    lines.append(
        "pair gap: excess squared-Euclidean cost of the training coupler over exact OT on fresh batches. "
        f"ctransform_ot runs with max_iter={cfg['ctransform_max_iter']} here (library default 500)."
    )
    lines.append(
        "straightness: Liu et al.'s E||(z1 - z0) - v(z_t, t)||^2 along the learned ODE (Euler, "
        f"{cfg['straight_steps']} steps). Train times on a shared machine are indicative only."
    )
    lines.append(
        "n/a: the sampler assumes an N(0, I) source (divsde, drift_sde) or a score model (vp_sde, ve_sde, never run)."
    )
    lines += [f"Note: {n}" for n in report["notes"]]
    return "\n".join(lines) + "\n"


def _mean_std(values: list[float]) -> str:
    m = sum(values) / len(values)
    sd = math.sqrt(sum((v - m) ** 2 for v in values) / (len(values) - 1)) if len(values) > 1 else 0.0
    return f"{m:.3f} ± {sd:.3f}"


def summary_lines(rows: list[dict[str, Any]], labels: list[str]) -> list[str]:
    """Mean ± sample std over seeds per (task, method): the noise level of each number."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["task"], row["method"]), []).append(row)
    header = ["task", "method", "seeds"] + [f"W2 {l}" for l in labels] + ["NFE dopri5", "train s", "train CPU s"]
    lines = ["Mean ± std over seeds:", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for (task, method), group in groups.items():
        cells = [task, method, str(len(group))]
        for label in labels:
            vals = [r["samplers"][label]["w2"] for r in group if label in r["samplers"]]
            cells.append(_mean_std(vals) if vals else "n/a")
        nfe = [float(r["samplers"]["dopri5"]["nfe"]) for r in group if "dopri5" in r["samplers"]]
        cells += [
            _mean_std(nfe) if nfe else "n/a",
            _mean_std([r["train_s"] for r in group]),
            _mean_std([r["train_cpu_s"] for r in group]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


def plot_trajectories(trajectories: dict[str, dict[str, torch.Tensor]], out_dir: Path) -> list[Path]:
    """One PNG per method: one panel per task, paths from t = 1 (blue) to t = 0 (red)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    targets = trajectories["_target"]
    written = []
    for method, per_task in trajectories.items():
        if method == "_target":
            continue
        fig, axes = plt.subplots(1, len(per_task), figsize=(5 * len(per_task), 5), squeeze=False)
        for ax, (task, traj) in zip(axes[0], per_task.items()):
            tgt = targets[task].numpy()
            ax.scatter(tgt[:, 0], tgt[:, 1], s=2, c="0.8", label="held-out target")
            tr = traj.numpy()
            ax.plot(tr[:, :, 0], tr[:, :, 1], c="olive", alpha=0.25, lw=0.6)
            ax.scatter(tr[0, :, 0], tr[0, :, 1], s=4, c="tab:blue", label="source (t = 1)")
            ax.scatter(tr[-1, :, 0], tr[-1, :, 1], s=4, c="tab:red", label="generated (t = 0)")
            ax.set_title(f"{method}: {task}")
            ax.set_aspect("equal")
            ax.legend(loc="upper right", fontsize=7)
        path = out_dir / f"trajectories_{method}.png"
        try:
            with atomic_path(path) as tmp:
                fig.savefig(tmp, dpi=90)
        finally:
            plt.close(fig)
        written.append(path)
    return written
