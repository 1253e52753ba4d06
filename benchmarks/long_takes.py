"""Long-take measures of a pretrained model (docs/long-takes.md): one JSON of numbers.

python benchmarks/long_takes.py --pretrained bandai-namco-2 --root ../shared/data/bandai-namco-2 --out long.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from flowkit_motion.eval.long_report import measure_long_takes
from flowkit_motion.eval.shipped import pretrained_evaluators
from flowkit_motion.method.packed import load_pretrained


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pretrained", default="bandai-namco-2")
    p.add_argument("--root", default=None, help="the dataset's folder (default: the loader's)")
    p.add_argument("--per-action", type=int, default=4, help="30-s takes per action for FID and accuracy")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default="long-takes.json")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    pipe = load_pretrained(args.pretrained, device="cpu")
    evaluator, _ = pretrained_evaluators(args.pretrained)
    res = measure_long_takes(
        pipe, evaluator, root=args.root, per_action=args.per_action, log=lambda k, v: print(k, v, flush=True)
    )
    Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
