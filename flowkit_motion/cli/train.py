"""``flowkit-motion train``: both stages of a method config (VQ-VAE, then the latent flow).

Example::

    flowkit-motion train --config dsdfm --data bandai-namco-2 --profile cpu-quick --out runs/dsdfm
    flowkit-motion train --config vpsde --profile cpu-quick --stage1-from runs/dsdfm --out runs/vpsde
    flowkit-motion train --config dsdfm --set stage2.objective.lambda_cl=1 --out runs/cl1
    flowkit-motion train --config dsdfm --profile tiny --data bvh-folder --data-root my_bvh \\
        --label-pattern '^(?P<label>[a-z]+)_' --set data.scale=0.01 --out runs/mine
"""

from __future__ import annotations

import argparse
import json
import os

from flowkit.devices import add_device_argument
from flowkit_motion.method.config import available_configs, load_config
from flowkit_motion.method.train import train_run


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train",
        help="train a method (stage 1 VQ-VAE + stage 2 flow) into a run folder",
        description="Train both stages of a method configuration. The resolved config is saved in the run folder.",
    )
    p.add_argument("--config", default="dsdfm", help=f"config name ({', '.join(available_configs())}) or a .toml path")
    p.add_argument("--data", default=None, help="dataset name (default: the config's data.name)")
    p.add_argument("--data-root", default=None, help="folder holding the dataset (default: the loader's)")
    p.add_argument(
        "--label-pattern",
        default=None,
        metavar="REGEX",
        help="bvh-folder: labels from file names, groups (?P<label>...) [(?P<style>...)]",
    )
    p.add_argument(
        "--profile", default=None, help="profile of the config, e.g. cpu-quick or paper (default: base = paper)"
    )
    p.add_argument(
        "--cond",
        choices=["action", "action+style", "style", "none"],
        default=None,
        help="condition factors of the drift (default: the config's data.cond)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config key, e.g. --set stage2.sampler.eta=0.5 (repeatable)",
    )
    p.add_argument(
        "--stage1-from",
        default=None,
        metavar="RUN",
        help="reuse the trained VQ-VAE of another run (shared latent space for baselines)",
    )
    p.add_argument("--out", required=True, help="run folder to create")
    again = p.add_mutually_exclusive_group()
    again.add_argument("--overwrite", action="store_true", help="replace an existing run folder")
    again.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted run in --out from its last checkpoints (same settings)",
    )
    add_device_argument(p, default=None, what="both training stages", unset="the config's [stage1/2.train] device")
    add_progress_arguments(p)
    p.set_defaults(func=run)


def add_progress_arguments(p: argparse.ArgumentParser) -> None:
    """``--progress`` / ``--no-progress``; neither: bars only when stderr is a terminal."""
    bars = p.add_mutually_exclusive_group()
    bars.add_argument(
        "--progress",
        dest="progress",
        action="store_const",
        const=True,
        default=None,
        help="progress bars even when stderr is not a terminal",
    )
    bars.add_argument(
        "--no-progress",
        dest="progress",
        action="store_const",
        const=False,
        help="no progress bars (default when stderr is not a terminal)",
    )


def run(args: argparse.Namespace) -> int:
    overrides = list(args.overrides)
    if args.data_root is not None:
        overrides.insert(0, f"data.root={json.dumps(args.data_root)}")
    if args.label_pattern is not None:
        overrides.insert(0, f"data.label_pattern={json.dumps(args.label_pattern)}")
    cfg = load_config(args.config, profile=args.profile, overrides=overrides, data=args.data, cond=args.cond)
    run_dir = train_run(
        cfg,
        args.out,
        stage1_from=args.stage1_from,
        progress=args.progress,
        device=args.device,
        overwrite=args.overwrite,
        resume=args.resume,
        command=getattr(args, "invocation", None),
    )
    if os.environ.get("RANK", "0") != "0":
        return 0  # under torchrun rank 0 reports
    print(f"run written to {run_dir}")
    print(f"  sample with: flowkit-motion sample --run {run_dir} --n 100 --out samples.npz")
    return 0
