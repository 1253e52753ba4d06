"""The ablation's plausibility table: foot skating, jerk and bone lengths of every measured
row beside the Real and Reconstruction rows (:mod:`flowkit_motion.eval.plausibility_table`).

Example:
    >>> plausibility_table([])
    ''
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from flowkit_motion.eval.plausibility import METRICS
from flowkit_motion.eval.plausibility_table import PLAUSIBILITY_BRIEF, format_estimate

__all__ = ["plausibility_table"]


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
