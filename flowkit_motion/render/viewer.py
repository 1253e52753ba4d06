"""A self-contained HTML page of animated 3D skeletons (no network, no libraries).

The page is one file: the hand-written canvas renderer (the ``static/`` scripts named in
``SCRIPTS``, inlined in order), its style sheet and the motions, quantised to int16 steps
of at most 1 mm around a per-motion origin and base64-encoded (100 motions of 60 frames
x 21 joints take about 1 MB). Each tile can be orbited, zoomed and panned, and downloads
its motion as BVH written in the page's JavaScript. The same page, in live mode, is what ``flowkit-motion serve`` shows.

Example:
    >>> import numpy as np
    >>> from flowkit_motion.data import get_skeleton
    >>> x = np.zeros((1, 2, 21, 3), np.float32)
    >>> html = page_html([Group("generated", x, [{"label": "walk", "index": 0}])],
    ...                  get_skeleton("bandai-namco-2"), fps=20)
    >>> html.startswith("<!DOCTYPE html>") and "http://" not in html and "https://" not in html
    True
"""

from __future__ import annotations

import base64
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Union

import numpy as np

from flowkit.fileio import atomic_write_text
from flowkit_motion.data.skeletons import Skeleton
from flowkit_motion.eval.plausibility import METRICS, foot_joints
from flowkit_motion.render.motion_stats import STATS, group_stats

__all__ = [
    "Group",
    "encode_motion",
    "decode_motion",
    "joint_sides",
    "skeleton_info",
    "page_html",
    "write_page",
    "STATIC",
    "SCRIPTS",
]

STATIC = Path(__file__).resolve().parent / "static"
# The page's scripts, inlined in this order: each but the last defines one global
# (flowkitLong, flowkitBVH, ...) that the later ones use; viewer.js starts the page.
SCRIPTS = ("viewer_long.js", "viewer_bvh.js", "viewer_tile.js", "viewer_panel.js", "viewer_live.js", "viewer.js")
MAX_STEP_M = 0.001  # quantisation step (metres) for motions spanning under 65 m


@dataclass
class Group:
    """Motions shown together under one heading (e.g. generated, real).

    Attributes:
        name: heading ("" = none).
        motions: (N, T, J, 3) array or a list of (T_i, J, 3) arrays, metres, Y up.
        captions: one dict per motion with any of ``label``, ``style``, ``sampler``, ``index``.
    """

    name: str
    motions: Union[np.ndarray, Sequence[np.ndarray]]
    captions: List[Dict[str, Any]] = field(default_factory=list)


def encode_motion(positions: np.ndarray) -> Dict[str, Any]:
    """One motion (T, J, 3) -> ``{frames, origin, step, data}`` (int16 base64, little-endian).

    The step is 1 mm, or coarser when the motion spans more than 65 m, so the error is at
    most half a step per coordinate.

    Example:
        >>> m = np.random.default_rng(0).normal(size=(3, 2, 3))
        >>> float(np.abs(decode_motion(encode_motion(m), 2) - m).max()) <= 0.0005
        True
    """
    x = np.asarray(positions, dtype=np.float64)
    if x.ndim != 3 or x.shape[-1] != 3 or x.shape[0] < 1:
        raise ValueError(f"positions: expected (T, J, 3), got {tuple(x.shape)}")
    if not np.isfinite(x).all():
        raise ValueError("positions: contains NaN or inf")
    lo, hi = x.min(axis=(0, 1)), x.max(axis=(0, 1))
    origin = (lo + hi) / 2
    step = max(MAX_STEP_M, float((hi - lo).max()) / 65000.0)
    q = np.round((x - origin) / step).astype("<i2")
    return {
        "frames": int(x.shape[0]),
        "origin": [float(v) for v in origin],
        "step": step,
        "data": base64.b64encode(q.tobytes()).decode("ascii"),
    }


def decode_motion(record: Dict[str, Any], joints: int) -> np.ndarray:
    """Inverse of :func:`encode_motion`: (frames, joints, 3) float64 metres."""
    q = np.frombuffer(base64.b64decode(record["data"]), dtype="<i2").astype(np.float64)
    return q.reshape(int(record["frames"]), joints, 3) * float(record["step"]) + np.asarray(record["origin"])


_LEFT = re.compile(r"(^|[_\W])(l|left)($|[_\W])|^left|left$|_l$|^l_", re.I)
_RIGHT = re.compile(r"(^|[_\W])(r|right)($|[_\W])|^right|right$|_r$|^r_", re.I)


def joint_sides(names: Sequence[str]) -> List[str]:
    """``"L"``, ``"R"`` or ``"C"`` per joint, read from its name (``Hand_L``, ``left_knee``).

    Example:
        >>> joint_sides(["Hips", "Hand_L", "right_knee", "LeftFoot"])
        ['C', 'L', 'R', 'L']
    """
    out = []
    for n in names:
        words = re.sub(r"([a-z])([A-Z])", r"\1_\2", n)  # LeftFoot -> Left_Foot
        if _LEFT.search(words):
            out.append("L")
        elif _RIGHT.search(words):
            out.append("R")
        else:
            out.append("C")
    return out


def skeleton_info(skeleton: Skeleton) -> Dict[str, Any]:
    """What the page needs of a skeleton: joint names, parents, sides, rest directions.

    Example:
        >>> from flowkit_motion.data import get_skeleton
        >>> info = skeleton_info(get_skeleton("bandai-namco-2"))
        >>> info["joints"][:2], info["parents"][:2], info["sides"][5]
        (['Hips', 'Spine'], [-1, 0], 'L')
    """
    rest = None if skeleton.rest_offsets is None else [[float(v) for v in o] for o in skeleton.rest_offsets]
    return {
        "name": skeleton.name,
        "joints": list(skeleton.joint_names),
        "parents": [int(p) for p in skeleton.parents],
        "sides": joint_sides(skeleton.joint_names),
        "rest_offsets": rest,
    }


def _template() -> str:
    html = (STATIC / "viewer.html").read_text(encoding="utf-8")
    html = html.replace("/*__CSS__*/", (STATIC / "viewer.css").read_text(encoding="utf-8"))
    js = "\n".join((STATIC / name).read_text(encoding="utf-8") for name in SCRIPTS)
    return html.replace("/*__JS__*/", js)


def _script_json(data: Any) -> str:
    # inside <script>, "</" would end the element and "<!--" would open a comment
    return json.dumps(data, separators=(",", ":")).replace("</", "<\\/").replace("<!--", "<\\!--")


def page_html(
    groups: Sequence[Group],
    skeleton: Skeleton,
    fps: float,
    title: str = "flowkit motion viewer",
    plots: Optional[Sequence[Dict[str, str]]] = None,
    live: Optional[Dict[str, Any]] = None,
    stats: bool = True,
    feet: Optional[Sequence[str]] = None,
) -> str:
    """The page as a string.

    Args:
        groups: motions to show; two or more groups are laid out side by side.
        skeleton: the motions' skeleton; fps: their frame rate; title: page heading.
        plots: ``[{"title": ..., "src": "data:image/png;base64,..."}]`` shown below the grid.
        live: ``{"api": "/api"}`` makes the page a client of ``flowkit-motion serve``.
        stats: print each motion's and each group's plausibility figures (foot skating,
            jerk, root jerk, bone std and deviation: :mod:`flowkit_motion.render.motion_stats`).
        feet: the joints that touch the floor (default: by name).

    Returns:
        the HTML text (every byte it needs is inside it).
    """
    J = skeleton.num_joints
    data_groups = []
    for g in groups:
        motions = list(g.motions)
        captions = list(g.captions) or [{"index": i} for i in range(len(motions))]
        if len(captions) != len(motions):
            raise ValueError(f"group {g.name!r}: {len(motions)} motions but {len(captions)} captions")
        recs = []
        for i, (m, c) in enumerate(zip(motions, captions)):
            m = np.asarray(m)
            if m.ndim != 3 or m.shape[1] != J:
                raise ValueError(
                    f"group {g.name!r}, motion {i}: expected (T, {J}, 3) for skeleton "
                    f"{skeleton.name!r}, got {tuple(m.shape)}"
                )
            recs.append({**encode_motion(m), "caption": {"index": i, **c}})
        data_groups.append({"name": g.name, "motions": recs, "stats": None})
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a positive number, got {fps!r}")
    if stats:
        if feet is not None:
            foot_joints(skeleton, feet)  # a named joint the skeleton lacks is an error, not a page without figures
        for g, d in zip(groups, data_groups):
            per, d["stats"] = group_stats([np.asarray(m) for m in g.motions], skeleton, fps, feet=feet)
            for rec, st in zip(d["motions"], per):
                rec["stats"] = st
    data = {
        "title": title,
        "fps": float(fps),
        "skeleton": skeleton_info(skeleton),
        "groups": data_groups,
        "plots": list(plots or []),
        "live": live,
        "stat_titles": {m: list(METRICS[m]) for m in STATS} if stats else {},
    }
    return _template().replace("/*__DATA__*/", _script_json(data))


def write_page(
    path: Union[str, os.PathLike], groups: Sequence[Group], skeleton: Skeleton, fps: float, **options: Any
) -> Path:
    """Write :func:`page_html` to ``path`` atomically (options as for :func:`page_html`).

    Example:
        >>> write_page("page.html", [Group("", x)], skeleton, 20)  # doctest: +SKIP
    """
    path = Path(path)
    if path.suffix.lower() not in (".html", ".htm"):
        raise ValueError(f"--out: expected an .html path, got {path}")
    return atomic_write_text(path, page_html(groups, skeleton, fps, **options))
