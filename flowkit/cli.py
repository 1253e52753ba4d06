"""The ``flowkit`` console command.

::

    flowkit list              # every registered component, its source, broken plug-ins
    flowkit list --json       # the same as JSON
    flowkit info              # versions, and which assignment solver exact_ot uses here
    flowkit toy2d --quick     # the 2-D toy benchmark (see flowkit.bench.toy2d)

``main(argv)`` returns the exit code, so it can be called from Python and tests.
"""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import sys
import warnings
from typing import Any, Optional, Sequence

import numpy
import scipy
import torch

import flowkit
from flowkit.bench import toy2d, toy2d_cli
from flowkit.cli_errors import guarded
from flowkit.couplers import auction
from flowkit.registry import Registry

# Modules whose Registry instances `flowkit list` reports, in this order. A module that
# does not exist yet (or has no registry) is left out rather than failing the listing.
_REGISTRY_MODULES = ("flowkit.couplers", "flowkit.drifts", "flowkit.samplers", "flowkit.objectives")


def registries() -> list[tuple[str, Registry]]:
    """(module name, Registry) for every flowkit registry that can be imported."""
    found: list[tuple[str, Registry]] = []
    for modname in _REGISTRY_MODULES:
        try:
            module = importlib.import_module(modname)
        except ModuleNotFoundError as exc:
            if exc.name != modname:
                raise  # a real import error inside flowkit must not hide
            continue
        seen: set[int] = set()
        for value in vars(module).values():
            if isinstance(value, Registry) and id(value) not in seen:
                seen.add(id(value))
                found.append((modname, value))
    return found


def collect() -> dict[str, Any]:
    """Everything `flowkit list` prints, as plain data.

    Returns:
        ``{"registries": [{"module", "group", "kind", "entries": [{"name", "source"}],
        "broken": [{"name", "source", "error"}]}]}``. Plug-in warnings raised while
        scanning are not re-emitted: the broken entries carry the same information.
    """
    out = []
    for modname, reg in registries():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # reported below, with the error, as data
            entries = reg.entries()
            broken = reg.broken()
        out.append(
            {
                "module": modname,
                "group": reg.group,
                "kind": reg.kind,
                "entries": [{"name": e.name, "source": e.source} for e in entries],
                "broken": [
                    {"name": b.name, "source": b.source, "error": f"{type(b.error).__name__}: {b.error}"}
                    for b in broken
                ],
            }
        )
    return {"registries": out}


def format_listing(data: dict[str, Any]) -> str:
    """Human-readable text of :func:`collect`'s result."""
    lines: list[str] = []
    broken_lines: list[str] = []
    for reg in data["registries"]:
        group = f"entry points {reg['group']!r}" if reg["group"] else "no plug-ins"
        lines.append(f"{reg['kind']}s  ({reg['module']}, {group})")
        width = max([len(e["name"]) for e in reg["entries"]] + [4])
        for e in reg["entries"]:
            lines.append(f"  {e['name']:<{width}}  {e['source']}")
        if not reg["entries"]:
            lines.append("  (none)")
        for b in reg["broken"]:
            broken_lines.append(f"  {reg['kind']} {b['name']!r} from {b['source']}: {b['error']}")
        lines.append("")
    lines.append("broken plug-ins:" if broken_lines else "broken plug-ins: none")
    lines.extend(broken_lines)
    return "\n".join(lines)


def _run_list(args: argparse.Namespace) -> int:
    data = collect()
    print(json.dumps(data, indent=2) if args.json else format_listing(data))
    has_broken = any(reg["broken"] for reg in data["registries"])
    return 1 if (args.strict and has_broken) else 0


def info() -> dict[str, Any]:
    """What ``flowkit info`` prints: versions, and exact_ot's active assignment solver.

    Returns:
        ``{"flowkit", "python", "torch", "numpy", "scipy", "numba", "torch_threads",
        "exact_ot_solver", "compiled_solver"}``; ``numba`` is None where it cannot be
        imported, ``compiled_solver`` False where exact_ot falls back to scipy.

    Example:
        >>> sorted(info())[:3]
        ['compiled_solver', 'exact_ot_solver', 'flowkit']
    """
    try:
        import numba  # the dependency whose breakage this command diagnoses

        numba_version: Optional[str] = numba.__version__
    except Exception:  # missing or broken: reported by the solver line
        numba_version = None
    return {
        "flowkit": getattr(flowkit, "__version__", "?"),
        "python": platform.python_version(),
        "torch": str(torch.__version__),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "numba": numba_version,
        "torch_threads": torch.get_num_threads(),
        "exact_ot_solver": auction.describe(),
        "compiled_solver": auction.available(),
    }


def _run_info(args: argparse.Namespace) -> int:
    data = info()
    if args.json:
        print(json.dumps(data, indent=2))
        return 0
    width = max(len(k) for k in data)
    for key, value in data.items():
        print(f"{key:<{width}}  {'not importable' if value is None else value}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of the ``flowkit`` command."""
    parser = argparse.ArgumentParser(prog="flowkit", description="flowkit: flow-matching components chosen by name.")
    parser.add_argument("--debug", action="store_true", help="print the traceback of a failure (also FLOWKIT_DEBUG=1)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    p_list = sub.add_parser(
        "list", help="list registered couplers, drifts, samplers (and objectives) and broken plug-ins"
    )
    p_list.add_argument("--json", action="store_true", help="print JSON instead of text")
    p_list.add_argument("--strict", action="store_true", help="exit with status 1 when a plug-in is broken")
    p_list.set_defaults(func=_run_list)
    p_info = sub.add_parser("info", help="versions, and which assignment solver exact_ot uses here (compiled or scipy)")
    p_info.add_argument("--json", action="store_true", help="print JSON instead of text")
    p_info.set_defaults(func=_run_info)

    p_toy = sub.add_parser(
        "toy2d", help="run the 2-D toy benchmark (couplers x samplers)", description=toy2d.__doc__.split("\n\n")[0]
    )
    toy2d_cli.add_arguments(p_toy)
    p_toy.set_defaults(func=toy2d_cli.run_from_args)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``flowkit`` console script.

    Args:
        argv: arguments without the program name (default: ``sys.argv[1:]``).

    Returns:
        Process exit code: 0, 1 (runtime failure), 2 (bad argument), 130/143 (interrupted).
    """
    args = build_parser().parse_args(argv)
    return guarded(f"flowkit {args.command}", lambda: args.func(args), debug=args.debug)


if __name__ == "__main__":
    sys.exit(main())
