"""The long-take figures of :func:`flowkit_motion.eval.long_report.measure_long_takes` as a
Markdown table, with the goals of docs/long-takes.md beside them (``evaluate --takes``, the
ablation's ``--long-takes``).

Example:
    >>> print(long_takes_markdown({"fid_long": 3.3, "fid_single": 0.8, "fid_ratio": 4.1}).splitlines()[2])
    | FID of 3-s windows cut from 30-s takes / of single windows | 3.3 / 0.8 (ratio 4.1) | ratio <= 1.5 |
"""

from __future__ import annotations

from typing import Any, Mapping

__all__ = ["LONG_ROWS", "long_takes_markdown"]

# (title, keys shown as "a / b (ratio c)" or "a / b", goal)
LONG_ROWS = (
    ("one 60-s take (s)", ("time_60s_take_s",), "<= 3"),
    ("root height / floor change over 60-s takes (m)", ("drift_root_m", "drift_floor_m"), "no drift"),
    (
        "FID of 3-s windows cut from 30-s takes / of single windows",
        ("fid_long", "fid_single", "fid_ratio"),
        "ratio <= 1.5",
    ),
    ("action accuracy of those cut windows / of single windows", ("acc_long", "acc_single"), ">= 0.9"),
    ("per-segment action accuracy (sequence)", ("segment_accuracy",), ">= 0.9"),
    (
        "jerk / skating within 0.5 s of a transition, over inside",
        ("seam_transitions_jerk", "seam_transitions_skating"),
        "<= 1.2",
    ),
    (
        "jerk / skating within 0.5 s of a window seam, over elsewhere",
        ("seam_windows_jerk", "seam_windows_skating"),
        "<= 1.2",
    ),
    ("continuation: first frame vs the clip's last pose (m)", ("continuation_first_frame_err_m",), "0"),
    (
        "continuation: velocity jump max / mean (m/frame²); real / model 95th pct.",
        ("continuation_jump_max", "continuation_jump_mean", "real_p95_velocity_change", "model_p95_velocity_change"),
        "<= real 95th pct.",
    ),
    ("in-between: given frames' error, max (m)", ("inbetween_err_max_m",), "<= 0.02"),
    (
        "edit legs: kept joints' error max / other joints' change mean (m)",
        ("edit_kept_err_max_m", "edit_free_change_mean_m"),
        "<= 0.02 kept",
    ),
)


def _fmt(v: Any) -> str:
    return "–" if v is None else f"{v:.4g}" if isinstance(v, float) else str(v)


def long_takes_markdown(res: Mapping[str, Any]) -> str:
    """Markdown: one line per measure of ``res`` (rows whose figures are all missing are left out).

    Args:
        res: :func:`~flowkit_motion.eval.long_report.measure_long_takes`' dict.

    Returns:
        The table with a caption line, or "" for an empty ``res``.
    """
    lines = ["| long takes | value | goal |", "|---|---|---|"]
    for title, keys, goal in LONG_ROWS:
        if not any(k in res for k in keys):
            continue
        vals = [_fmt(res.get(k)) for k in keys]
        if keys[-1] == "fid_ratio":
            text = f"{vals[0]} / {vals[1]} (ratio {vals[2]})"
        elif len(keys) == 4:
            text = f"{vals[0]} / {vals[1]}; {vals[2]} / {vals[3]}"
        else:
            text = " / ".join(vals)
        lines.append(f"| {title} | {text} | {goal} |")
    if len(lines) == 2:
        return ""
    n = res.get("fid_windows")
    cap = (
        f"\n\n{n} cut windows against as many single windows; docs/long-takes.md defines each measure.\n" if n else "\n"
    )
    return "\n".join(lines) + cap
