"""The package layout: a cheap top-level import, no second name for a module, and every
public name defined in exactly one module."""

from __future__ import annotations

import ast
import importlib
import pkgutil
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import pytest

import flowkit_motion

PACKAGE_DIR = Path(flowkit_motion.__file__).parent

# names that every module of a family defines by contract (the sub-command protocol of
# flowkit_motion.cli: each command module has register(subparsers) and run(args); a
# runnable module's entry point is main)
PROTOCOL = {("flowkit_motion.cli.", "register"), ("flowkit_motion.cli.", "run"), ("flowkit_motion.", "main")}


def test_import_flowkit_motion_loads_neither_torch_nor_scipy():
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", "import flowkit_motion"], capture_output=True, text=True, check=True
    )
    modules = {line.rsplit("|", 1)[-1].strip() for line in proc.stderr.splitlines() if line.startswith("import time:")}
    assert "flowkit_motion" in modules  # the importtime output was parsed
    heavy = sorted(m for m in modules if m.split(".")[0] in ("torch", "scipy"))
    assert not heavy, f"import flowkit_motion imports {heavy[:5]}"


def test_the_public_api_resolves_lazily():
    from flowkit_motion.method.config import available_configs, load_config
    from flowkit_motion.method.pipeline import load
    from flowkit_motion.method.train import train_run

    assert flowkit_motion.load is load and flowkit_motion.train_run is train_run
    assert flowkit_motion.load_config is load_config and flowkit_motion.available_configs is available_configs
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        flowkit_motion.nothing


@pytest.mark.parametrize(
    "old",
    [
        "flowkit_motion.api",
        "flowkit_motion.config",
        "flowkit_motion.models",
        "flowkit_motion.pipeline",
        "flowkit_motion.run",
        "flowkit_motion.stage2",
    ],
)
def test_the_old_module_paths_are_gone(old):
    # one name per module: the old paths of the first re-layout are not served any more
    # (run folders written then still load: tests/motion/method/test_old_runs.py)
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module(old)


def _public_modules() -> list[str]:
    names = ["flowkit_motion"]
    for info in pkgutil.walk_packages([str(PACKAGE_DIR)], prefix="flowkit_motion."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            names.append(info.name)
    return names


def _defined_public_names(module: str) -> set[str]:
    """Names a module's own source defines at top level and exports (its ``__all__`` when it has one)."""
    mod = importlib.import_module(module)
    tree = ast.parse(Path(mod.__file__).read_text())
    defined = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            defined.add(node.name)
        elif isinstance(node, ast.Assign):
            defined.update(t.id for t in node.targets if isinstance(t, ast.Name))
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            defined.add(node.target.id)
    exported = getattr(mod, "__all__", None)
    return {n for n in defined if not n.startswith("_") and (exported is None or n in exported)}


def test_every_public_name_is_defined_in_one_module():
    modules = _public_modules()
    assert {"flowkit_motion.method.pipeline", "flowkit_motion.vqvae.train", "flowkit_motion.cli.sample"} <= set(modules)
    where = defaultdict(list)
    for module in modules:
        for name in _defined_public_names(module):
            if not any(module.startswith(prefix) and name == n for prefix, n in PROTOCOL):
                where[name].append(module)
    twice = {name: mods for name, mods in where.items() if len(mods) > 1}
    assert not twice, f"public names defined in more than one module: {twice}"
