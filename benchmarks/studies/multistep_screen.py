"""Multistep ODE solvers against Euler at the same network evaluations, on a pretrained model.

A multistep rule reuses the previous step's drift, so at 5 guided steps (10 evaluations)
it is second order for free. Two of the field's rules, scored like every sampling row of
docs/quality.md:

- ``dpmpp_2m``: flowkit's DPM-Solver++(2M) (:mod:`flowkit.samplers.dpm_solver`);
- ``ab2``: variable-step Adams-Bashforth 2 on the velocity,
  ``z <- z - h [(1 + r/2) v_k - (r/2) v_{k-1}]``, ``r = h_k / h_{k-1}`` (registered here as
  a plug-in sampler: it was measured and not shipped).

    python benchmarks/studies/multistep_screen.py --repeats 10 --threads 2 euler:4:1.5 dpmpp_2m:4:1.5 ab2:4:1.5
    python benchmarks/studies/multistep_screen.py --repeats 10 --threads 2 --steps 10 euler:8:1 dpmpp_2m:8:1 ab2:8:1

Each argument is ``sampler:shift:guidance`` (``--steps`` steps each, default 5); n = 1000
motions, seed 0, the model's shipped evaluators (docs/quality.md has the table).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional

import torch

from flowkit.samplers import register
from flowkit.samplers.euler import EulerSampler

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared helpers
from common import print_header  # noqa: E402


@register("ab2")
class AdamsBashforth2(EulerSampler):  # Euler's options and grid, its own update
    def step(self, ctx, z, t, t_next):
        v, h = ctx.model(z, t), t - t_next
        previous = ctx.state.get("previous")
        ctx.state["previous"] = (v, h)
        if previous is None:
            return z - h * v
        v_prev, h_prev = previous
        r = h / h_prev
        return z - h * ((1.0 + r / 2.0) * v - (r / 2.0) * v_prev)


def main(argv: Optional[list[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("settings", nargs="+", help="sampler:shift:guidance, e.g. dpmpp_2m:3:2")
    ap.add_argument("--pretrained", default="bandai-namco-2")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    parsed = []
    for s in args.settings:
        try:
            name, shift, w = s.split(":")
            parsed.append((name, float(shift), float(w)))
        except ValueError:
            ap.error(f"setting {s!r}: expected sampler:shift:guidance, e.g. dpmpp_2m:3:2")
    import flowkit.samplers

    for name, _, _ in parsed:
        if name not in flowkit.samplers.names():
            ap.error(f"unknown sampler {name!r}; valid: {', '.join(flowkit.samplers.names())}")
    torch.set_num_threads(args.threads)
    import flowkit_motion
    from flowkit_motion.eval.protocol import evaluate_samples
    from flowkit_motion.eval.shipped import pretrained_evaluators

    pipe = flowkit_motion.load_pretrained(args.pretrained)
    action_ev, style_ev = pretrained_evaluators(args.pretrained)
    print_header()
    print(f"{args.pretrained}, {args.steps} steps, n = {args.n}, R = {args.repeats}, seed 0")
    print(
        f"{'sampler':10s} {'shift':>5s} {'w':>4s} {'evals':>5s} {'FID':>7s}"
        f" {'prec':>6s} {'recall':>6s} {'acc':>6s} {'style':>6s}"
    )
    for name, shift, w in parsed:
        sampler = {"name": name, "steps": args.steps, "shift": shift}
        samples = pipe.sample(args.n, sampler=sampler, guidance=w, seed=0)
        row = evaluate_samples(
            samples, n=args.n, repeats=args.repeats, seed=0, evaluator=action_ev, style_evaluator=style_ev, log=None
        )["rows"]["Generated"]
        evals = args.steps * (2 if w != 1.0 else 1)
        m = {k: row[k]["mean"] for k in ("fid", "precision", "recall", "accuracy", "style_accuracy")}
        print(
            f"{name:10s} {shift:5.1f} {w:4.1f} {evals:5d} {m['fid']:7.4f} {m['precision']:6.3f} {m['recall']:6.3f} "
            f"{m['accuracy']:6.3f} {m['style_accuracy']:6.3f}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
