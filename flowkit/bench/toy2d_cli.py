"""Command line of the 2-D toy benchmark: ``flowkit toy2d`` and ``benchmarks/toy2d.py``.

Example:
    >>> import argparse
    >>> parser = argparse.ArgumentParser()
    >>> add_arguments(parser)
    >>> config_from_args(parser.parse_args(["--quick"])).steps
    60
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Optional

import flowkit.couplers
from flowkit.bench import toy2d
from flowkit.bench.toy2d import PREFETCH_MODES, QUICK, TASKS, Config, run, task_name


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``flowkit toy2d`` / ``benchmarks/toy2d.py``."""
    d = Config()
    parser.add_argument("--out", type=Path, default=Path("out/toy2d"), help="output folder (default ./out/toy2d)")
    parser.add_argument(
        "--quick",
        action="store_true",
        help="tiny smoke run (seconds): " + ", ".join(f"{k}={v}" for k, v in QUICK.items()),
    )
    parser.add_argument("--steps", type=int, default=None, help=f"training steps per row (default {d.steps})")
    parser.add_argument("--batch", type=int, default=None, help=f"batch size (default {d.batch})")
    parser.add_argument("--lr", type=float, default=None, help=f"Adam learning rate (default {d.lr})")
    parser.add_argument("--hidden", type=int, default=None, help=f"MLP width (default {d.hidden})")
    parser.add_argument("--depth", type=int, default=None, help=f"MLP hidden layers (default {d.depth})")
    parser.add_argument(
        "--n-eval", type=int, default=None, dest="n_eval", help=f"held-out points for W2 (default {d.n_eval})"
    )
    parser.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    parser.add_argument("--seeds", type=int, default=1, help="number of seeds to repeat every row with (default 1)")
    parser.add_argument(
        "--threads", type=int, default=d.threads, help="torch threads (default 1: timings compare per core)"
    )
    parser.add_argument(
        "--tasks",
        nargs="+",
        default=None,
        type=_task_arg,
        metavar="TASK",
        help=f"tasks: {', '.join(TASKS)} (default: all)",
    )
    parser.add_argument("--couplers", nargs="+", default=None, help="couplers (default: every registered one)")
    parser.add_argument("--no-dsdfm", action="store_true", help="skip the dsdfm row (lambda_cl=0.3)")
    parser.add_argument(
        "--dsdfm-coupler", default=d.dsdfm_coupler, help=f"coupler of the dsdfm row (default {d.dsdfm_coupler})"
    )
    parser.add_argument(
        "--ctransform-max-iter",
        type=int,
        default=d.ctransform_max_iter,
        help=f"L-BFGS iterations of ctransform_ot here (default {d.ctransform_max_iter})",
    )
    parser.add_argument("--no-torchcfm", action="store_true", help="skip the torchcfm comparison row")
    parser.add_argument(
        "--prefetch",
        choices=PREFETCH_MODES,
        default=d.prefetch,
        help=f"where training batches are drawn and coupled (default {d.prefetch}); process: one worker "
        "process, off the training step's critical path when a core is free",
    )


def _task_arg(name: str) -> str:
    try:
        return task_name(name)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def config_from_args(args: argparse.Namespace) -> Config:
    """A :class:`Config` from parsed options (``--quick`` sets the small defaults)."""
    base = dict(QUICK) if args.quick else {}
    for key in ("steps", "batch", "lr", "hidden", "depth", "n_eval"):
        value = getattr(args, key)
        if value is not None:
            base[key] = value
    cfg = Config(
        seed=args.seed,
        seeds=args.seeds,
        threads=args.threads,
        ctransform_max_iter=args.ctransform_max_iter,
        dsdfm=not args.no_dsdfm,
        dsdfm_coupler=args.dsdfm_coupler,
        torchcfm=not args.no_torchcfm,
        prefetch=args.prefetch,
        **base,
    )
    if args.tasks:
        cfg.tasks = list(args.tasks)
    cfg.couplers = args.couplers
    try:
        cfg.check()
    except ValueError as exc:  # name the command-line option, not the field
        msg = str(exc)
        field_name = msg.split(" ", 1)[0]
        if field_name in Config.__dataclass_fields__:
            msg = f"--{field_name.replace('_', '-')}{msg[len(field_name) :]}"
        raise ValueError(msg) from None

    for name in list(cfg.couplers or []) + [cfg.dsdfm_coupler]:
        try:
            flowkit.couplers.get(name)
        except KeyError as exc:
            raise ValueError(f"--couplers/--dsdfm-coupler: {exc.args[0] if exc.args else exc}") from None
    return cfg


def run_from_args(args: argparse.Namespace) -> int:
    """CLI entry: run and print where the results went."""
    cfg = config_from_args(args)
    start = time.perf_counter()
    run(cfg, args.out)
    print(f"wrote {args.out}/results.md, results.json and trajectory PNGs in {time.perf_counter() - start:.0f} s")
    return 0


def main(argv: Optional[list[str]] = None) -> int:
    """``python -m flowkit.bench.toy2d_cli [options]`` (or ``flowkit toy2d``)."""
    parser = argparse.ArgumentParser(prog="toy2d", description=toy2d.__doc__.split("\n\n")[0])
    add_arguments(parser)
    return run_from_args(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
