"""Stick-figure rendering: animations (GIF, MP4) and filmstrips (PNG), headless.

Motions are drawn in 2D with a fixed orthographic camera (yaw 35 deg, pitch 20 deg, Y up)
that we project ourselves: 2D axes with one LineCollection per figure, updated in place
each frame, are an order of magnitude faster than mplot3d (a 4x4 grid of 60-frame clips
renders in a few seconds). Each panel has a floor grid at the clip's lowest point and the
root's trail on the floor.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import List, Optional, Sequence, Union

import numpy as np

from flowkit.fileio import atomic_path
from flowkit_motion.data.skeletons import Skeleton, get_skeleton

__all__ = [
    "render_gif",
    "render_mp4",
    "render_animation",
    "render_filmstrip",
    "project",
    "as_motion_list",
    "ffmpeg_exe",
]

_CHAIN_COLORS = ["#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2"]


def project(points: np.ndarray, yaw_deg: float = 35.0, pitch_deg: float = 20.0) -> np.ndarray:
    """Orthographic projection (..., 3) -> (..., 2): turn about Y by yaw, tilt about X by pitch."""
    y, p = np.deg2rad(yaw_deg), np.deg2rad(pitch_deg)
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    r = rx @ ry
    q = np.asarray(points, dtype=np.float64) @ r.T
    return q[..., :2]


def as_motion_list(motions) -> List[np.ndarray]:
    """Accept (T, J, 3), (N, T, J, 3) or a list of (T_i, J, 3); return a list of float arrays."""
    if hasattr(motions, "detach"):
        motions = motions.detach().cpu().numpy()
    if isinstance(motions, np.ndarray):
        if motions.ndim == 3:
            motions = [motions]
        elif motions.ndim == 4:
            motions = list(motions)
        else:
            raise ValueError(f"motions: expected (T, J, 3) or (N, T, J, 3), got {motions.shape}")
    out = []
    for i, m in enumerate(motions):
        a = np.asarray(m, dtype=np.float64)
        if a.ndim != 3 or a.shape[-1] != 3 or a.shape[0] < 1:
            raise ValueError(f"motions[{i}]: expected (T, J, 3), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"motions[{i}]: contains NaN or inf")
        out.append(a)
    if not out:
        raise ValueError("motions: empty")
    return out


def _grid(n: int, cols: Optional[int]) -> tuple:
    c = cols or int(np.ceil(np.sqrt(n)))
    return int(np.ceil(n / c)), c


class _Panel:
    """One axes: static floor grid + trail, and a LineCollection of bones updated per frame."""

    def __init__(self, ax, motion: np.ndarray, skel: Skeleton, title: str, yaw: float, pitch: float):
        LineCollection = matplotlib_api().LineCollection
        self.m = motion
        self.skel = skel
        floor = float(motion[..., 1].min())
        root = motion[:, skel.root]
        lo = motion[..., [0, 2]].min(axis=(0, 1)) - 0.3
        hi = motion[..., [0, 2]].max(axis=(0, 1)) + 0.3
        step = 0.5
        xs = np.arange(np.floor(lo[0] / step) * step, hi[0] + 1e-9, step)
        zs = np.arange(np.floor(lo[1] / step) * step, hi[1] + 1e-9, step)
        grid = [np.array([[x, floor, zs[0]], [x, floor, zs[-1]]]) for x in xs]
        grid += [np.array([[xs[0], floor, z], [xs[-1], floor, z]]) for z in zs]
        ax.add_collection(LineCollection([project(g, yaw, pitch) for g in grid], colors="#cccccc", linewidths=0.6))
        trail = root.copy()
        trail[:, 1] = floor
        self.trail2d = project(trail, yaw, pitch)
        (self.trail,) = ax.plot([], [], color="#888888", linewidth=1.0)
        self.p2d = project(motion, yaw, pitch)  # (T, J, 2)
        self.chains = [list(c) for c in skel.chains]
        colors = []
        for ci, c in enumerate(self.chains):
            colors += [_CHAIN_COLORS[ci % len(_CHAIN_COLORS)]] * (len(c) - 1)
        self.segs_index = [(c[k], c[k + 1]) for c in self.chains for k in range(len(c) - 1)]
        self.lines = LineCollection(self._segments(0), colors=colors, linewidths=2.0, capstyle="round")
        ax.add_collection(self.lines)
        allp = np.concatenate([self.p2d.reshape(-1, 2), *[project(g, yaw, pitch) for g in grid]])
        mn, mx = allp.min(0), allp.max(0)
        ctr, half = (mn + mx) / 2, (mx - mn).max() / 2 + 0.05
        ax.set_xlim(ctr[0] - half, ctr[0] + half)
        ax.set_ylim(ctr[1] - half, ctr[1] + half)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        for s in ax.spines.values():
            s.set_visible(False)
        if title:
            ax.set_title(title, fontsize=8)

    def _segments(self, t: int) -> np.ndarray:
        t = min(t, self.p2d.shape[0] - 1)  # shorter clips hold their last pose
        idx = np.array(self.segs_index)
        return np.stack([self.p2d[t, idx[:, 0]], self.p2d[t, idx[:, 1]]], axis=1)

    def update(self, t: int) -> None:
        self.lines.set_segments(self._segments(t))
        k = min(t, self.p2d.shape[0] - 1) + 1
        self.trail.set_data(self.trail2d[:k, 0], self.trail2d[:k, 1])


def matplotlib_api():
    """:mod:`flowkit_motion.render.mpl` (matplotlib on the Agg backend), imported on its first use."""
    from flowkit_motion.render import mpl  # the one deferred import of matplotlib (see that module)

    return mpl


def _figure(n: int, cols: Optional[int], panel_size: float):
    mpl = matplotlib_api()
    rows, c = _grid(n, cols)
    fig = mpl.Figure(figsize=(c * panel_size, rows * panel_size), dpi=80)
    mpl.FigureCanvasAgg(fig)
    axes = [fig.add_subplot(rows, c, i + 1) for i in range(n)]
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.01, top=0.94 if n > 1 else 0.92, wspace=0.02, hspace=0.12)
    return fig, axes


def render_animation(
    motions,
    skeleton: Union[str, Skeleton],
    out: Union[str, os.PathLike],
    titles: Optional[Sequence[str]] = None,
    fps: float = 20,
    cols: Optional[int] = None,
    panel_size: float = 2.5,
    yaw: float = 35.0,
    pitch: float = 20.0,
) -> Path:
    """Animate one or many motions in a grid; ``.gif`` (Pillow) or ``.mp4`` (ffmpeg or the ``mp4`` extra).

    Args:
        motions: (T, J, 3), (N, T, J, 3) or a list of (T_i, J, 3), metres, Y up.
        skeleton: Skeleton or name. out: output path (.gif or .mp4).
        titles: one per motion (e.g. the label). fps: playback rate. cols: grid columns.
    Returns:
        the written path (written to a temp file first, then renamed).
    """
    mpl = matplotlib_api()
    skel = get_skeleton(skeleton) if isinstance(skeleton, str) else skeleton
    ms = as_motion_list(motions)
    for i, m in enumerate(ms):
        if m.shape[1] != skel.num_joints:
            raise ValueError(f"motions[{i}]: {m.shape[1]} joints, skeleton {skel.name!r} has {skel.num_joints}")
    if titles is not None and len(titles) != len(ms):
        raise ValueError(f"titles: expected {len(ms)}, got {len(titles)}")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a positive number, got {fps!r}")
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix == ".gif":
        writer = mpl.PillowWriter(fps=fps)
    elif suffix == ".mp4":
        mpl.matplotlib.rcParams["animation.ffmpeg_path"] = ffmpeg_exe()
        writer = mpl.FFMpegWriter(fps=fps)
    else:
        raise ValueError(f"out: expected a .gif or .mp4 path, got {out}")
    fig, axes = _figure(len(ms), cols, panel_size)
    panels = [_Panel(ax, m, skel, titles[i] if titles else "", yaw, pitch) for i, (ax, m) in enumerate(zip(axes, ms))]
    T = max(m.shape[0] for m in ms)
    with atomic_path(out) as tmp:
        if suffix == ".gif":
            _write_gif_blit(fig, panels, T, fps, tmp)
        else:
            with writer.saving(fig, str(tmp), dpi=80):
                for t in range(T):
                    for p in panels:
                        p.update(t)
                    writer.grab_frame()
    return out


def ffmpeg_exe() -> str:
    """The ffmpeg to write MP4 with: the one on PATH, else the binary in the imageio-ffmpeg wheel.

    Raises:
        FileNotFoundError: neither is there (the message names the extra to install).
    """
    exe = shutil.which("ffmpeg")
    if exe:
        return exe
    try:
        import imageio_ffmpeg
    except ImportError:
        raise FileNotFoundError(
            "MP4 output needs ffmpeg: pip install 'flowkit[mp4]' (the imageio-ffmpeg wheel ships one), or write a .gif"
        ) from None
    return imageio_ffmpeg.get_ffmpeg_exe()


def _write_gif_blit(fig, panels, T: int, fps: float, path: Path) -> None:
    """Draw the static parts once, then per frame only the bones and trails (blitting)."""
    Image = matplotlib_api().Image
    canvas = fig.canvas
    for p in panels:
        p.lines.set_animated(True)
        p.trail.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    frames = []
    for t in range(T):
        canvas.restore_region(background)
        for p in panels:
            p.update(t)
            p.lines.axes.draw_artist(p.trail)
            p.lines.axes.draw_artist(p.lines)
        rgba = np.asarray(canvas.buffer_rgba())
        frames.append(Image.fromarray(rgba[..., :3].copy()).quantize(colors=64, method=Image.Quantize.MEDIANCUT))
    duration = int(round(1000.0 / fps))
    frames[0].save(
        path,
        format="GIF",
        save_all=True,
        append_images=frames[1:],
        duration=duration,
        loop=0,
        optimize=False,
        disposal=1,
    )


def render_gif(
    motions,
    skeleton: Union[str, Skeleton],
    out: Union[str, os.PathLike],
    titles: Optional[Sequence[str]] = None,
    fps: float = 20,
    **options,
) -> Path:
    """GIF animation of one or many motions (see :func:`render_animation`).

    Example:
        >>> render_gif(samples.positions[:16], "bandai-namco-2", "grid.gif", titles=names)  # doctest: +SKIP
    """
    out = Path(out)
    if out.suffix.lower() != ".gif":
        raise ValueError(f"out: expected a .gif path, got {out}")
    return render_animation(motions, skeleton, out, titles=titles, fps=fps, **options)


def render_mp4(
    motions,
    skeleton: Union[str, Skeleton],
    out: Union[str, os.PathLike],
    titles: Optional[Sequence[str]] = None,
    fps: float = 20,
    **options,
) -> Path:
    """MP4 animation (ffmpeg on PATH or the ``mp4`` extra, see :func:`ffmpeg_exe`; FileNotFoundError otherwise)."""
    out = Path(out)
    if out.suffix.lower() != ".mp4":
        raise ValueError(f"out: expected a .mp4 path, got {out}")
    return render_animation(motions, skeleton, out, titles=titles, fps=fps, **options)


def render_filmstrip(
    motions,
    skeleton: Union[str, Skeleton],
    out: Union[str, os.PathLike],
    titles: Optional[Sequence[str]] = None,
    frames: int = 6,
    panel_size: float = 1.8,
    yaw: float = 35.0,
    pitch: float = 20.0,
) -> Path:
    """PNG: one row per motion, ``frames`` evenly spaced poses per row (first to last).

    Example:
        >>> render_filmstrip(x[:4], "bandai-namco-2", "strip.png", titles=labels)  # doctest: +SKIP
    """
    skel = get_skeleton(skeleton) if isinstance(skeleton, str) else skeleton
    ms = as_motion_list(motions)
    if titles is not None and len(titles) != len(ms):
        raise ValueError(f"titles: expected {len(ms)}, got {len(titles)}")
    if not isinstance(frames, int) or frames < 1:
        raise ValueError(f"frames: expected a positive int, got {frames!r}")
    out = Path(out)
    if out.suffix.lower() != ".png":
        raise ValueError(f"out: expected a .png path, got {out}")
    for i, m in enumerate(ms):
        if m.shape[1] != skel.num_joints:
            raise ValueError(f"motions[{i}]: {m.shape[1]} joints, skeleton {skel.name!r} has {skel.num_joints}")
    fig, axes = _figure(len(ms) * frames, frames, panel_size)
    for i, m in enumerate(ms):
        ts = np.linspace(0, m.shape[0] - 1, frames).round().astype(int)
        for k, t in enumerate(ts):
            # the row's title replaces "t=0" on its first panel (long titles would be clipped)
            label = str(titles[i])[:28] if (titles and k == 0) else f"t={t}"
            p = _Panel(axes[i * frames + k], m, skel, label, yaw, pitch)
            p.update(int(t))
    with atomic_path(out) as tmp:
        fig.savefig(str(tmp), dpi=80, format="png")
    return out
