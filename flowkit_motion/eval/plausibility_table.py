"""Plausibility rows of an evaluation: Real, Reconstruction and the generated set side by side.

The Real row measures the real test windows (the centred 60-frame window of every test
clip, ``clips.windows(length, "eval")``), the Reconstruction row those very windows
through the run's VQ-VAE, the generated row the sample file. All three use the Real
windows' floor (:func:`~flowkit_motion.eval.plausibility.floor_height`), the same feet and
the dataset's standing actions (measured on the train clips), so their figures compare.

Example:
    >>> from flowkit_motion.data import load_dataset, load_samples  # doctest: +SKIP
    >>> test, train = load_dataset("bandai-namco-2", split="test"), load_dataset("bandai-namco-2")  # doctest: +SKIP
    >>> rows = plausibility_rows(load_samples("gen.npz"), test, train)  # doctest: +SKIP
    >>> print(plausibility_markdown(rows))  # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any, Callable, Optional, Sequence

import numpy as np

from flowkit_motion.eval.footlock import foot_lock as lock_feet
from flowkit_motion.eval.plausibility import METRICS, floor_height, measure_plausibility, standing_actions

__all__ = ["PLAUSIBILITY_BRIEF", "format_estimate", "plausibility_markdown", "plausibility_rows"]

# the columns of compact tables (the ablation's, the model card's, the per-action table)
PLAUSIBILITY_BRIEF = ("skating", "contact_moving", "jerk", "root_jerk", "bone_std", "bone_deviation")


def plausibility_rows(
    samples: Any,
    test: Any,
    train: Any,
    *,
    name: str = "Generated",
    reconstruct: Optional[Callable[[np.ndarray], np.ndarray]] = None,
    feet: Optional[Sequence[str]] = None,
    batch_size: int = 512,
    foot_lock: bool = False,
) -> dict[str, Any]:
    """Plausibility summaries of the Real, Reconstruction (with ``reconstruct``) and generated sets.

    Args:
        samples: a :class:`flowkit_motion.data.MotionSamples` (positions (N, T, J, 3) at
            the test clips' fps and skeleton).
        test: the real test clips (:class:`flowkit_motion.data.MotionClips`).
        train: the real train clips (their standing actions).
        name: the generated row's name.
        reconstruct: motions -> motions (a run's VQ-VAE round trip): adds the
            ``Reconstruction`` row.
        feet: joint names touching the floor (default: by name, see
            :func:`~flowkit_motion.eval.plausibility.foot_joints`).
        batch_size: windows per ``reconstruct`` call.
        foot_lock: add the row ``"<name> + foot lock"``: the generated motions after
            :func:`flowkit_motion.eval.footlock.foot_lock` (the model's own row stays).

    Returns:
        {"metrics", "feet", "floor", "fps", "standing", "windows" (real windows measured),
        "rows": {row: {metric: {"mean", "interval", "n"}}}, "actions": {row: {action:
        {metric: ...}}}}; rows in the order Real, [Reconstruction,] name[, name + foot lock].
    """
    length = int(samples.positions.shape[1])
    x, y = test.windows(length, mode="eval")
    skel, fps = test.skeleton, float(test.fps)
    if abs(float(samples.fps) - fps) > 1e-6:
        raise ValueError(f"samples: {samples.fps} fps but the real clips have {fps}")
    standing = standing_actions(train)
    floor = floor_height(x, skel, feet)
    sets = {"Real": (x, y, list(test.label_names))}
    if reconstruct is not None:
        xr = np.concatenate([np.asarray(reconstruct(x[s : s + batch_size])) for s in range(0, len(x), batch_size)])
        if xr.shape != x.shape:
            raise ValueError(f"reconstruct returned shape {xr.shape} for windows of shape {x.shape}")
        sets["Reconstruction"] = (xr, y, list(test.label_names))
    labels = np.asarray(samples.labels, dtype=np.int64)
    sets[name] = (samples.positions, labels if (labels >= 0).all() else None, list(samples.label_names))
    if foot_lock:
        sets[f"{name} + foot lock"] = (lock_feet(samples.positions, skel, feet=feet),) + sets[name][1:]
    rows, actions = {}, {}
    for row, (pos, lab, names) in sets.items():
        s = measure_plausibility(pos, skel, fps, lab, names, feet=feet, floor=floor, standing=standing).summary()
        rows[row], actions[row] = s["all"], s["actions"]
    return {
        "metrics": list(METRICS),
        "feet": s["feet"],
        "floor": floor,
        "fps": fps,
        "standing": standing,
        "windows": int(len(x)),
        "rows": rows,
        "actions": actions,
    }


def format_estimate(e: Optional[dict[str, Any]]) -> str:
    """``mean ± interval`` with digits for the value's size; "–" where there is none.

    Example:
        >>> format_estimate({"mean": 62.84, "interval": 3.07}), format_estimate({"mean": None})
        ('62.8 ± 3.1', '–')
    """
    if not e or e.get("mean") is None:
        return "–"
    m, i = e["mean"], e.get("interval") or 0.0
    digits = 4 if abs(m) < 0.1 else 3 if abs(m) < 10 else 1
    return f"{m:.{digits}f} ± {i:.{digits}f}"


def _title(m: str) -> str:
    title, unit, direction = METRICS[m]
    return f"{title} ({unit}) {direction}"


def plausibility_markdown(plaus: dict[str, Any], per_action: bool = True) -> str:
    """The rows of :func:`plausibility_rows` as Markdown: every measure over all actions,
    then (``per_action``) the compact columns per action and row."""
    rows = plaus["rows"]
    cols = plaus["metrics"]
    lines = [
        "| Plausibility | " + " | ".join(_title(m) for m in cols) + " |",
        "|---|" + "|".join("---" for _ in cols) + "|",
    ]
    lines += [f"| {r} | " + " | ".join(format_estimate(rows[r][m]) for m in cols) + " |" for r in rows]
    out = "\n".join(lines) + (
        f"\n\nPlausibility: mean of per-action means ± 95% interval; {plaus['windows']} real test windows; "
        f"feet {', '.join(plaus['feet'])}; floor {plaus['floor']:.3f} m; standing-foot figure over "
        f"{', '.join(plaus['standing']) or 'no standing action'}. ↓ lower is better, → closer to Real.\n"
    )
    acts = plaus.get("actions") or {}
    if per_action and any(acts.values()):
        brief = [m for m in PLAUSIBILITY_BRIEF if m in cols]
        lines = [
            "| Action | Set | " + " | ".join(_title(m) for m in brief) + " |",
            "|---|---|" + "|".join("---" for _ in brief) + "|",
        ]
        names = list(dict.fromkeys(a for r in acts for a in acts[r]))
        for a in names:
            for r in acts:
                if a in acts[r]:
                    e = acts[r][a]
                    cells = [
                        "–" if m == "contact_moving" and a not in plaus["standing"] else format_estimate(e[m])
                        for m in brief
                    ]
                    lines.append(f"| {a} | {r} | " + " | ".join(cells) + " |")
        out += "\n" + "\n".join(lines) + "\n"
    return out
