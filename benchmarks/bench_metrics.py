"""Speed of flowkit.metrics (targets from issue 6).

Targets (2 CPU cores):
  - every metric for 1,000 vs 1,000 30-d features, 20 repeats (fresh subsets / pairs per
    repeat, as the evaluation protocol does): <= 5 s in total;
  - precision/recall for 5,000 vs 5,000 30-d features: <= 5 s.

Each timing is the median of ``--runs`` runs. Run: python benchmarks/bench_metrics.py
"""

from __future__ import annotations

import argparse

import torch
from common import median_time

from flowkit import metrics as M


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=3, help="runs per timing (median reported)")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    g = torch.Generator().manual_seed(0)
    n, d, classes, repeats = 1000, 30, 10, 20
    real = torch.randn(n, d, generator=g)
    fake = torch.randn(n, d, generator=g) * 1.1 + 0.1
    labels = torch.arange(n) % classes
    logits = torch.randn(n, classes, generator=g)

    per_metric = {
        "fid": lambda gen: M.fid(fake, real),
        "kid (100 subsets of 1000)": lambda gen: M.kid(fake, real, generator=gen),
        "precision_recall (k=3)": lambda gen: dict(zip(("precision", "recall"), M.precision_recall(real, fake))),
        "diversity (200 pairs)": lambda gen: M.diversity(fake, generator=gen),
        "multimodality (20 pairs x 10)": lambda gen: M.multimodality(fake, labels, generator=gen),
        "accuracy": lambda gen: M.accuracy(logits, labels),
    }
    rows = []
    total = 0.0
    for name, fn in per_metric.items():
        t = median_time(lambda: M.repeat(fn, repeats=repeats), args.runs)
        total += t
        rows.append((f"{name}, 1000 vs 1000, x{repeats}", t, None))
    rows.append((f"ALL metrics, 1000 vs 1000, x{repeats}", total, 5.0))
    big_r = torch.randn(5000, d, generator=g)
    big_f = torch.randn(5000, d, generator=g) + 0.2
    rows.append(
        ("precision_recall, 5000 vs 5000, x1", median_time(lambda: M.precision_recall(big_r, big_f), args.runs), 5.0)
    )

    print(f"flowkit.metrics benchmark: {d}-d features, torch threads = {args.threads}, median of {args.runs} runs")
    print(f"| {'case':<48} | {'seconds':>8} | {'target':>7} | ok |")
    print(f"|{'-' * 50}|{'-' * 10}|{'-' * 9}|----|")
    for name, t, target in rows:
        tgt = f"{target:.1f}" if target else "-"
        ok = ("yes" if t <= target else "NO") if target else ""
        print(f"| {name:<48} | {t:8.3f} | {tgt:>7} | {ok:<3}|")


if __name__ == "__main__":
    main()
