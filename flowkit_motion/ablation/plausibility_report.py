"""The ablation's plausibility table: foot skating, jerk and bone lengths of every measured
row beside the Real and Reconstruction rows (:mod:`flowkit_motion.eval.plausibility_table`),
and the long-take figures of rows measured with ``--long-takes``.

Example:
    >>> plausibility_table([])
    ''
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from flowkit_motion.eval.plausibility import METRICS
from flowkit_motion.eval.plausibility_table import PLAUSIBILITY_BRIEF, format_estimate

__all__ = ["long_takes_table", "plausibility_table"]


def plausibility_table(rows: Sequence[Mapping[str, Any]], cols: Sequence[str] = PLAUSIBILITY_BRIEF) -> str:
    """Markdown: Real and Reconstruction (from the first row that has them), then every row
    measured with plausibility, over all actions (mean of action means ± 95% interval).

    Args:
        rows: finished ablation rows (``measure_row`` results with ``id``, ``label``).
        cols: the measures shown (names of :data:`flowkit_motion.eval.plausibility.METRICS`).

    Returns:
        The table and its caption, or "" when no row has plausibility (rows measured before it existed).
    """
    have = [r for r in rows if r.get("plausibility")]
    if not have:
        return ""
    head = ["Method"] + [f"{METRICS[m][0]} ({METRICS[m][1]}) {METRICS[m][2]}" for m in cols]
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    first = have[0]["plausibility"]["rows"]
    for name in ("Real", "Reconstruction"):
        if name in first:
            title = "Real (test windows)" if name == "Real" else "Reconstruction (VQ-VAE, of the first row's run)"
            out.append(f"| {title} | " + " | ".join(format_estimate(first[name].get(m)) for m in cols) + " |")
    for r in have:
        own = r["plausibility"]["rows"].get(r["id"], {})
        out.append(f"| {r['label']} | " + " | ".join(format_estimate(own.get(m)) for m in cols) + " |")
    p = have[0]["plausibility"]
    missing = len([r for r in rows if r.get("group") != "time-to-quality"]) - len(have)
    note = f"; {missing} rows measured without plausibility are not shown" if missing > 0 else ""
    return (
        "\n".join(out) + f"\n\nEvery motion of a row's n samples; Real: the {p['windows']} centred test windows; feet "
        f"{', '.join(p['feet'])}; standing-foot figure over the standing actions only. Per action: each row's "
        f"`plausibility.actions` in rows/*.json{note}.\n"
    )


def long_takes_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """Markdown: the long-take figures (``ablation --long-takes``) of every row that has them.

    Args:
        rows: finished ablation rows; those with a ``long_takes`` dict
            (:func:`flowkit_motion.eval.long_report.measure_long_takes`) are shown.

    Returns:
        The table, or "" when no row has long takes (the default ablation).

    Example:
        >>> long_takes_table([{"label": "a"}])
        ''
    """
    have = [r for r in rows if r.get("long_takes")]
    if not have:
        return ""
    cols = [
        ("FID cut / single", ("fid_long", "fid_single")),
        ("acc. cut / single", ("acc_long", "acc_single")),
        ("segment acc.", ("segment_accuracy",)),
        ("transition jerk / skating ratio", ("seam_transitions_jerk", "seam_transitions_skating")),
        ("window-seam jerk / skating ratio", ("seam_windows_jerk", "seam_windows_skating")),
        ("in-between / edit kept err. (m)", ("inbetween_err_max_m", "edit_kept_err_max_m")),
        ("root / floor drift (m)", ("drift_root_m", "drift_floor_m")),
    ]
    out = [
        "| Method | " + " | ".join(c for c, _ in cols) + " |",
        "|" + "|".join("---" for _ in range(len(cols) + 1)) + "|",
    ]
    for r in have:
        lt = r["long_takes"]
        cells = [" / ".join("–" if lt.get(k) is None else f"{lt[k]:.3g}" for k in keys) for _, keys in cols]
        out.append(f"| {r['label']} | " + " | ".join(cells) + " |")
    n = have[0]["long_takes"].get("fid_windows")
    return (
        "\n".join(out)
        + f"\n\n3-s windows cut from 30-s takes ({n} per row) against as many single windows; docs/long-takes.md.\n"
    )
