"""Tables (Markdown) and ratios from finished ablation rows (plots: :mod:`flowkit_motion.ablation.plots`).

Paper numbers are HumanAct12 numbers from the paper's own tables. They are shown in a
separate column labelled "paper, HumanAct12 (reference only)": the measured numbers are on
Bandai-Namco-2 with another evaluator, so only the within-project comparisons (DSDFM vs
VPSDE/VESDE vs the ablations, and ratios) are meaningful, never the absolute values.

Example:
    >>> text, ratios = tables_markdown([], {"profile": "tiny"})
    >>> text.startswith("# ")
    True
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Optional, Sequence

from flowkit_motion.ablation.plausibility_report import plausibility_table

# paper, HumanAct12: Table 3 (unconditional) and Table 4 (action-conditional)
PAPER_T3 = {
    "vpsde": {"train_min": 42.93, 100: (2.54, 16.74), 500: (9.93, 15.63), 1000: (18.09, 14.31)},
    "vesde": {"train_min": 40.57, 100: (2.68, 16.49), 500: (9.48, 14.92), 1000: (16.12, 14.17)},
    "dsdfm": {"train_min": 25.33, 100: (1.60, 13.61), 500: (5.03, 12.86), 1000: (10.33, 12.24)},
}
PAPER_T4 = {
    "vpsde": {"train_min": 12.54, 100: (2.47, 0.092), 500: (4.95, 0.088), 1000: (6.51, 0.080)},
    "vesde": {"train_min": 12.57, 100: (2.35, 0.094), 500: (4.48, 0.089), 1000: (6.62, 0.078)},
    "dsdfm": {"train_min": 7.02, 100: (1.01, 0.073), 500: (2.15, 0.068), 1000: (4.82, 0.054)},
}
PAPER_UNCOND = {  # Tables 1 and 5: FID, KID, precision, recall, diversity, params
    "dsdfm": "12.86 / 0.10 / 0.75 / 0.85 / 18.41 / 15M",
    "vpsde": "15.63 / 0.29 / 0.64 / 0.68 / 17.00 / 24M",
    "vesde": "14.92 / 0.36 / 0.59 / 0.65 / 16.21 / 28M",
}
PAPER_COND = {  # Table 2: FID, accuracy, diversity, multimodality
    "real": "0.020 / 0.997 / 6.850 / 2.450",
    "dsdfm": "0.068 / 0.994 / 6.851 / 2.455 (15M)",
}
REF = "paper, HumanAct12 (reference only)"


def _fmt(m: Optional[Mapping[str, Any]], digits: int = 3) -> str:
    if not m:
        return "—"
    mean, iv = m["mean"], m.get("interval")
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "nan"
    d = digits if abs(mean) < 100 else 1
    return f"{mean:.{d}f} ± {iv:.{d}f}" if iv is not None else f"{mean:.{d}f}"


def _num(x: Any, digits: int = 3) -> str:
    if x is None:
        return "—"
    if isinstance(x, float):
        if math.isnan(x):
            return "nan"
        return f"{x:.{digits}g}" if abs(x) < 1e-2 and x != 0 else f"{x:.{digits}f}"
    return str(x)


def _params(n: Optional[int]) -> str:
    if n is None:
        return "—"
    return f"{n / 1e6:.2f}M" if n >= 1e5 else f"{n / 1e3:.1f}k"


def row_metric(row: Mapping[str, Any], name: str) -> Optional[Mapping[str, Any]]:
    return row.get("metrics", {}).get(name)


def row_mean(row: Optional[Mapping[str, Any]], name: str) -> Optional[float]:
    m = None if row is None else row_metric(row, name)
    return None if m is None else m["mean"]


def rows_by_id(rows: Sequence[Mapping[str, Any]]) -> dict[str, Mapping[str, Any]]:
    return {r["id"]: r for r in rows}


def _table(head: Sequence[str], lines: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    out += ["| " + " | ".join(line) + " |" for line in lines]
    return "\n".join(out) + "\n"


def group_rows(rows: Sequence[Mapping[str, Any]], group: str) -> list[Mapping[str, Any]]:
    return [r for r in rows if r.get("group") == group]


def _real_line(rows: Sequence[Mapping[str, Any]], cols: Sequence[str]) -> Optional[list[str]]:
    for r in rows:
        if r.get("real"):
            return ["Real (test split)"] + [_fmt(r["real"].get(c)) for c in cols]
    return None


def _reconstruction_line(rows: Sequence[Mapping[str, Any]], cols: Sequence[str]) -> Optional[list[str]]:
    for r in rows:
        if r.get("reconstruction"):
            snap = "snapped" if r.get("snap") else "not snapped"
            return [f"Reconstruction (VQ-VAE, {snap})"] + [_fmt(r["reconstruction"].get(c)) for c in cols]
    return None


# ---------------------------------------------------------------------------- tables
def table3(rows: Sequence[Mapping[str, Any]]) -> str:
    t3 = group_rows(rows, "table3")
    if not t3:
        return ""
    steps = sorted({r["params"]["steps"] for r in t3})
    by = {(r["params"]["method"], r["params"]["steps"]): r for r in t3}
    head = ["Method", "Epochs", "Stage-2 training (s)"] + [f"{s} steps: inference s / FID (samples/s)" for s in steps]
    head += [f"{REF}: Tab. 3 uncond. / Tab. 4 action (train min; s/FID at 100, 500, 1000)"]
    lines = []
    for method in ("vpsde", "vesde", "dsdfm"):
        have = [by.get((method, s)) for s in steps]
        first = next((r for r in have if r), None)
        if first is None:
            continue
        cells = [first["label"], _num(first["train"].get("epochs")), _num(first["train"].get("stage2_train_s"), 1)]
        for r in have:
            if r is None:
                cells.append("not run")
            else:
                cells.append(
                    f"{r['timing']['inference_s']:.3f} / {_fmt(row_metric(r, 'fid'), 2)} "
                    f"({r['timing']['samples_per_s']:.0f})"
                )
        ref = []
        for paper in (PAPER_T3, PAPER_T4):
            p = paper[method]
            ref.append(f"{p['train_min']} min; " + ", ".join(f"{p[s][0]}/{p[s][1]}" for s in (100, 500, 1000)))
        cells.append(" — ".join(ref))
        lines.append(cells)
    b = t3[0]["timing"]["batch"]
    return (
        _table(head, lines) + f"\nAction-conditional models (labels balanced over the 10 actions); inference s = "
        f"median wall time of one batch of {b} (stage-2 sampling + decoding), after one warm-up batch; "
        "FID ± 95% interval over the protocol's repeats.\n"
    )


def ratios(rows: Sequence[Mapping[str, Any]]) -> tuple[str, dict[str, Any]]:
    """The paper's efficiency claims as measured ratios (Markdown and a dict)."""
    by = rows_by_id(rows)
    t3 = group_rows(rows, "table3")
    train = {}
    for r in t3:
        train.setdefault(r["params"]["method"], r["train"].get("stage2_train_s"))
    out: dict[str, Any] = {}
    lines = []
    for base in ("vpsde", "vesde"):
        if train.get("dsdfm") and train.get(base):
            v = train["dsdfm"] / train[base]
            p3 = PAPER_T3["dsdfm"]["train_min"] / PAPER_T3[base]["train_min"]
            p4 = PAPER_T4["dsdfm"]["train_min"] / PAPER_T4[base]["train_min"]
            out[f"train_dsdfm_over_{base}"] = v
            lines.append(
                [
                    f"stage-2 training time DSDFM / {base.upper()} (same epochs)",
                    f"{p3:.2f} (Tab. 3), {p4:.2f} (Tab. 4)",
                    f"{v:.2f}",
                    "yes" if v < 1 else "no",
                ]
            )
    steps = sorted({r["params"]["steps"] for r in t3})
    for s in steps:
        d, v = by.get(f"t3-dsdfm-s{s}"), by.get(f"t3-vpsde-s{s}")
        if d and v:
            ratio = d["timing"]["inference_s"] / v["timing"]["inference_s"]
            only = d["timing"]["sample_s"] / v["timing"]["sample_s"]
            out[f"inference_dsdfm_over_vpsde_s{s}"] = ratio
            out[f"sampling_only_dsdfm_over_vpsde_s{s}"] = only
            paper = ""
            if s in PAPER_T3["dsdfm"]:
                paper = (
                    f"{PAPER_T3['dsdfm'][s][0] / PAPER_T3['vpsde'][s][0]:.2f} (Tab. 3), "
                    f"{PAPER_T4['dsdfm'][s][0] / PAPER_T4['vpsde'][s][0]:.2f} (Tab. 4)"
                )
            lines.append(
                [
                    f"inference time DSDFM / VPSDE at {s} steps",
                    paper or "—",
                    f"{ratio:.3f} (stage-2 sampling alone: {only:.3f})",
                    "yes" if ratio < 1 else "no",
                ]
            )
    one = by.get("cond-derode1")
    top = max(steps) if steps else None
    vp = by.get(f"t3-vpsde-s{top}") if top else None
    if one and vp:
        sp = vp["timing"]["inference_s"] / one["timing"]["inference_s"]
        sp_only = vp["timing"]["sample_s"] / one["timing"]["sample_s"]
        out["speedup_derode1_over_vpsde_max_steps"] = sp
        out["sampling_only_speedup_derode1_over_vpsde_max_steps"] = sp_only
        lines.append(
            [
                f"speed-up of DerODE 1 step over VPSDE {top} steps (FID {_fmt(row_metric(one, 'fid'), 2)} vs "
                f"{_fmt(row_metric(vp, 'fid'), 2)})",
                "not reported",
                f"{sp:.1f}x (stage-2 sampling alone: {sp_only:.0f}x)",
                "faster"
                + (
                    " and FID no worse"
                    if (row_mean(one, "fid") or 0) <= (row_mean(vp, "fid") or 0)
                    else ", but FID worse"
                ),
            ]
        )
    if not lines:
        return "", out
    text = _table(["Claim", "paper", "measured (sampling + decoding)", "DSDFM better?"], lines)
    return text, out


def metric_table(
    rows: Sequence[Mapping[str, Any]],
    cols: Sequence[str],
    extra: Sequence[tuple[str, Any]] = (),
    ref: Optional[Mapping[str, str]] = None,
    real: bool = True,
) -> str:
    if not rows:
        return ""
    head = ["Method"] + [c.capitalize() if c != "fid" and c != "kid" else c.upper() for c in cols]
    head += [name for name, _ in extra]
    if ref is not None:
        head.append(REF)
    lines = []
    if real:
        line = _real_line(rows, cols)
        if line:
            line += ["—"] * len(extra) + ([ref.get("real", "—")] if ref is not None else [])
            lines.append(line)
        line = _reconstruction_line(rows, cols)
        if line:
            lines.append(line + ["—"] * len(extra) + (["—"] if ref is not None else []))
    for r in rows:
        cells = [r["label"]] + [_fmt(row_metric(r, c)) for c in cols] + [fn(r) for _, fn in extra]
        if ref is not None:
            cells.append(ref.get(r.get("params", {}).get("method", ""), "—"))
        lines.append(cells)
    return _table(head, lines)


UNCOND_COLS = ("fid", "kid", "precision", "recall", "diversity")
COND_COLS = ("fid", "accuracy", "diversity", "multimodality")


def _train_s(r: Mapping[str, Any]) -> str:
    return _num(r["train"].get("stage2_train_s"), 1)


def _params_cell(r: Mapping[str, Any]) -> str:
    t = r["train"]
    return f"{_params(t.get('params_stage2'))} (+{_params(t.get('params_stage1'))} VQ-VAE)"


def _disp(r: Mapping[str, Any]) -> str:
    d = r.get("displacement")
    if not d:
        return "—"
    pred = d.get("notes_prediction")
    return f"{d['latent_std']:.4g}" + (f" (notes {pred:.4g})" if pred is not None else "")


def _disp_m(r: Mapping[str, Any]) -> str:
    d = r.get("displacement")
    return "—" if not d else f"{d['motion_m']:.4g}"


def _time_cell(r: Mapping[str, Any]) -> str:
    return f"{r['timing']['inference_s']:.3f}"


# ------------------------------------------------------------------ time to quality
def time_to_reach(curve: Sequence[Mapping[str, Any]], threshold: float) -> Optional[float]:
    """Training seconds of the first snapshot whose FID is at most ``threshold`` (None: never).

    The answer is on the snapshot grid (the curve is not interpolated): a method is
    credited with a threshold only once a snapshot it actually produced reaches it.

    Args:
        curve: ``{"train_s", "fid"}`` points in training order.
        threshold: the FID to reach.

    Returns:
        The ``train_s`` of the first point with ``fid <= threshold``, or None.

    Example:
        >>> curve = [{"train_s": 10.0, "fid": 9.0}, {"train_s": 20.0, "fid": 4.0}, {"train_s": 30.0, "fid": 5.0}]
        >>> time_to_reach(curve, 4.5), time_to_reach(curve, 3.0)
        (20.0, None)
    """
    for point in curve:
        fid = point["fid"]
        if fid is not None and math.isfinite(fid) and fid <= threshold:
            return float(point["train_s"])
    return None


def ttq_thresholds(rows: Sequence[Mapping[str, Any]], base: str = "vpsde") -> list[tuple[str, float]]:
    """The shared FID thresholds: the final FID of ``base``'s curve and twice it (none without it).

    Example:
        >>> rows = [{"group": "time-to-quality", "params": {"method": "vpsde"}, "final_fid": 2.5}]
        >>> ttq_thresholds(rows)
        [('VPSDE final FID', 2.5), ('2 x VPSDE final FID', 5.0)]
    """
    for r in group_rows(rows, "time-to-quality"):
        if r["params"].get("method") == base:
            f = float(r["final_fid"])
            return [(f"{base.upper()} final FID", f), (f"2 x {base.upper()} final FID", 2 * f)]
    return []


def ttq_table(rows: Sequence[Mapping[str, Any]]) -> tuple[str, dict[str, Any]]:
    """The time-to-quality table (Markdown) and its numbers (method -> threshold label -> seconds)."""
    ttq = group_rows(rows, "time-to-quality")
    if not ttq:
        return "", {}
    thresholds = ttq_thresholds(ttq)
    head = ["Method", "sampler", "snapshots (every k epochs)", "final FID", "stage-2 training (s, clock)"]
    head += [f"s to FID <= {v:.3f} ({name})" for name, v in thresholds]
    head += [f"vs VPSDE ({name})" for name, _ in thresholds]
    reached: dict[str, dict[str, Optional[float]]] = {
        r["params"]["method"]: {name: time_to_reach(r["curve"], v) for name, v in thresholds} for r in ttq
    }
    vp = reached.get("vpsde", {})
    lines = []
    for r in ttq:
        m = r["params"]["method"]
        sampler = ", ".join(f"{k} {v}" for k, v in r["sampler"].items() if k != "name")
        cells = [
            r["label"],
            f"{r['sampler']['name']} ({sampler})" if sampler else r["sampler"]["name"],
            f"{len(r['curve'])} (k = {r['eval'].get('every_epochs')})",
            f"{r['final_fid']:.3f}",
            _num(r["curve"][-1]["train_s"], 1),
        ]
        cells += [
            _num(reached[m][name], 1) if reached[m][name] is not None else "not reached" for name, _ in thresholds
        ]
        for name, _ in thresholds:
            mine, base = reached[m][name], vp.get(name)
            cells.append(f"{mine / base:.2f}" if mine is not None and base else "—")
        lines.append(cells)
    n = ttq[0]["eval"]["n"]
    text = _table(head, lines) + (
        f"\nFID of every EMA snapshot on n = {n} generated motions (one repeat of the protocol, the same noise and "
        "reference set for every snapshot), computed after training; the seconds are the stage-2 trainer's clock, "
        "which stops while snapshots are written. A time is that of the first snapshot reaching the threshold (no "
        "interpolation), so it is resolved to one snapshot interval.\n"
    )
    return text, {"thresholds": dict(thresholds), "seconds": reached}


def tables_markdown(rows: Sequence[Mapping[str, Any]], header: Mapping[str, Any]) -> tuple[str, dict[str, Any]]:
    """Every table of the finished rows, with a provenance header; returns (markdown, ratios)."""
    rows = list(rows)
    parts = [f"# DSDFM ablation on Bandai-Namco-2 — profile {header.get('profile')}\n"]
    prov = sorted({(r["provenance"]["device"], r["provenance"]["commit"]) for r in rows if "provenance" in r})
    dates = sorted(r["provenance"]["date"] for r in rows if "provenance" in r)
    parts.append(f"- rows: {len(rows)}; measured {dates[0] if dates else '—'} to {dates[-1] if dates else '—'}")
    for dev, commit in prov:
        parts.append(f"- device: {dev}; commit: {commit}")
    if header.get("description"):
        parts.append(f"- profile: {header['description']}")
    measured = [r for r in rows if r.get("group") != "time-to-quality"]
    if measured:
        ev = measured[0].get("eval", {})
        parts.append(
            f"- evaluation: n = {ev.get('n')} per set, R = {ev.get('repeats')} repeats, mean ± 1.96·std/√R; "
            f"seed {measured[0]['provenance']['seed']}"
        )
    parts.append(f"- missing rows: {', '.join(header.get('missing', [])) or 'none'}\n")
    if header.get("stale"):
        parts.append(f"- of these, measured on an older training or code and not shown: {', '.join(header['stale'])}\n")
    ratio_text, ratio_values = ratios(rows)
    ttq_text, ttq_values = ttq_table(rows)
    if ttq_values:
        ratio_values["time_to_quality"] = ttq_values
    sections = [
        ("Table 3 analogue: training and inference time vs FID", table3(rows)),
        ("The paper's efficiency claims, as ratios", ratio_text),
        (
            "Table 2 analogue: action-conditional",
            metric_table(group_rows(rows, "cond"), COND_COLS, [("#params", _params_cell)], PAPER_COND),
        ),
        (
            "Tables 1 and 5 analogue: unconditional",
            metric_table(group_rows(rows, "uncond"), UNCOND_COLS, [("#params", _params_cell)], PAPER_UNCOND),
        ),
        (
            "Coupler ablation (with stage-2 training cost)",
            metric_table(group_rows(rows, "coupler"), COND_COLS, [("stage-2 training (s)", _train_s)], real=False),
        ),
        (
            "lambda_cl ablation",
            metric_table(group_rows(rows, "lambda"), COND_COLS, [("stage-2 training (s)", _train_s)], real=False),
        ),
        (
            "DivSDE eta (100 steps): diversity and the displacement over DerODE alone",
            metric_table(
                group_rows(rows, "eta"),
                COND_COLS,
                [("latent displacement std", _disp), ("motion displacement (m)", _disp_m)],
            ),
        ),
        (
            "Sampler steps",
            metric_table(
                group_rows(rows, "steps"),
                COND_COLS,
                [
                    ("steps", lambda r: _num(r["params"].get("steps"))),
                    ("NFE", lambda r: _num(int(r["nfe_per_batch"]))),
                    ("inference s", _time_cell),
                    ("latent displacement std", _disp),
                ],
                real=False,
            ),
        ),
        ("Latent: z vs zq, snap to codebook", metric_table(group_rows(rows, "latent"), COND_COLS, real=False)),
        ("Plausibility: foot skating, jerk, bone lengths", plausibility_table(rows)),
        ("Time to quality: FID against stage-2 training seconds", ttq_text),
    ]
    for title, body in sections:
        if body:
            parts.append(f"## {title}\n\n{body}")
    return "\n".join(parts) + "\n", ratio_values


__all__ = [
    "PAPER_T3",
    "PAPER_T4",
    "metric_table",
    "ratios",
    "table3",
    "tables_markdown",
    "time_to_reach",
    "ttq_table",
    "ttq_thresholds",
]
