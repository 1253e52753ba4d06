"""Training curves of a run: losses and learning rate of both stages, as PNG.

Each stage's trainer writes ``metrics.csv`` (``flowkit.train.metrics_csv``) into its
folder (``RUN/stage1``, ``RUN/stage2``); runs trained before that file existed still have
``metrics.jsonl``, which is read instead.

Example:
    >>> plot_run("runs/dsdfm", "runs/dsdfm/curves.png")  # doctest: +SKIP
"""

from __future__ import annotations

import base64
import io
import json
import math
import os
from pathlib import Path
from typing import Dict, List, Optional, Union

from flowkit.fileio import atomic_path
from flowkit.train.metrics_csv import read_metrics_csv
from flowkit_motion.render.stick import matplotlib_api

__all__ = ["STAGES", "read_stage_metrics", "plot_run", "plot_png_bytes", "plot_images"]

STAGES = (("stage1", "stage 1: motion VQ-VAE"), ("stage2", "stage 2: latent flow"))
# columns that are bookkeeping or diagnostics on another scale, not loss terms
_NOT_LOSSES = {
    "step",
    "epoch",
    "lr",
    "steps_per_s",
    "wall_s",
    "grad_norm",
    "mpjpe_mm",
    "perplexity",
    "used_codes",
    "reset_codes",
}


def read_stage_metrics(folder: Union[str, os.PathLike]) -> Optional[Dict[str, List[float]]]:
    """Columns logged by one trainer folder (``metrics.csv``, else ``metrics.jsonl``); None if neither."""
    folder = Path(folder)
    if (folder / "metrics.csv").is_file():
        return read_metrics_csv(folder / "metrics.csv")
    path = folder / "metrics.jsonl"
    if not path.is_file():
        return None
    records = []
    lines = path.read_text(encoding="utf-8").splitlines()
    for n, line in enumerate(lines, start=1):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            if n < len(lines):  # only the last line may be torn by a kill
                raise ValueError(f"{path}: line {n}: not JSON") from None
    keys: List[str] = []
    for r in records:
        keys += [k for k in r if k not in keys]
    return {k: [_num(r.get(k)) for r in records] for k in keys}


def _num(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _figure(run_dir: Path):
    mpl = matplotlib_api()
    stages = [(name, title, read_stage_metrics(run_dir / name)) for name, title in STAGES]
    stages = [s for s in stages if s[2] and s[2].get("step")]
    if not stages:
        raise FileNotFoundError(
            f"{run_dir}: no training metrics (stage1/metrics.csv or stage2/metrics.csv); is it a run folder?"
        )
    fig = mpl.Figure(figsize=(10, 3.4 * len(stages)), dpi=90)
    mpl.FigureCanvasAgg(fig)
    for row, (_name, title, cols) in enumerate(stages):
        steps = cols["step"]
        ax = fig.add_subplot(len(stages), 2, 2 * row + 1)
        losses = [k for k in cols if k not in _NOT_LOSSES]
        marker = "o" if len(steps) < 4 else None  # a short run's single points stay visible
        for k in losses:
            ax.plot(steps, cols[k], label=k, linewidth=1.4, marker=marker)
        positive = all(v > 0 for k in losses for v in cols[k] if math.isfinite(v))
        if losses and positive:
            ax.set_yscale("log")
        ax.set_title(f"{title}: losses", fontsize=10)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        if losses:
            ax.legend(fontsize=8)
        ax2 = fig.add_subplot(len(stages), 2, 2 * row + 2)
        if "lr" in cols:
            ax2.plot(steps, cols["lr"], color="#d1343a", linewidth=1.4, marker=marker)
        ax2.set_title(f"{title}: learning rate", fontsize=10)
        ax2.set_xlabel("step")
        ax2.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_run(run_dir: Union[str, os.PathLike], out: Union[str, os.PathLike]) -> Path:
    """Draw both stages' losses and learning rate into one PNG (written atomically).

    Args:
        run_dir: a run folder (``RUN/stage1``, ``RUN/stage2`` hold the trainers' logs).
        out: output ``.png``.
    Returns:
        the written path.
    Raises:
        FileNotFoundError: the run has no metrics; ValueError: ``out`` is not a .png.
    """
    out = Path(out)
    if out.suffix.lower() != ".png":
        raise ValueError(f"--out: expected a .png path, got {out}")
    fig = _figure(Path(run_dir))
    with atomic_path(out) as tmp:
        fig.savefig(str(tmp), format="png")
    return out


def plot_png_bytes(run_dir: Union[str, os.PathLike]) -> bytes:
    """The PNG of :func:`plot_run` as bytes (for embedding in the viewer page)."""
    buf = io.BytesIO()
    _figure(Path(run_dir)).savefig(buf, format="png")
    return buf.getvalue()


def plot_images(run_dir: Union[str, os.PathLike]) -> List[Dict[str, str]]:
    """The run's curves as ``[{"title", "src": PNG data URI}]`` for the viewer page ([] when it logged none)."""
    try:
        png = plot_png_bytes(run_dir)
    except FileNotFoundError:
        return []
    return [
        {
            "title": "losses and learning rate per step",
            "src": "data:image/png;base64," + base64.b64encode(png).decode("ascii"),
        }
    ]
