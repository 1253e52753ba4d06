"""Old import paths of flowkit_motion, kept working: each warns once and re-exports its new module.

The old modules have no files: a file at the old path would make every later change to
the new module a change in two places. Instead one table maps each old dotted name to its
new one, and an import hook serves the old name as a thin module that forwards every
attribute (public or not) to the new module.

Example:
    >>> import warnings
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     from flowkit_motion.stage2 import LatentStats
    >>> LatentStats.__module__
    'flowkit_motion.method.latents'
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings
from typing import Any, Callable, Optional, Sequence

# old dotted name -> new dotted name
MOVED: dict[str, str] = {
    "flowkit_motion.api": "flowkit_motion",
    "flowkit_motion.models": "flowkit_motion.vqvae",
    "flowkit_motion.models.vqvae": "flowkit_motion.vqvae.model",
    "flowkit_motion.models.quantizer": "flowkit_motion.vqvae.quantizer",
    "flowkit_motion.models.stage1": "flowkit_motion.vqvae.train",
    "flowkit_motion.models.profiles": "flowkit_motion.vqvae.presets",
    "flowkit_motion.config": "flowkit_motion.method.config",
    "flowkit_motion.stage2": "flowkit_motion.method.stage2",
    "flowkit_motion.pipeline": "flowkit_motion.method.pipeline",
    "flowkit_motion.run": "flowkit_motion.method.train",
}

# names an old module had that now live elsewhere or under another name: old module ->
# {old name: "new.module:new_name"}
RENAMED: dict[str, dict[str, str]] = {
    "flowkit_motion.config": {
        "RESOLVED_NAME": "flowkit_motion.method.rundir:CONFIG_FILE",
        "read_run_config": "flowkit_motion.method.rundir:read_run_config",
    },
    "flowkit_motion.pipeline": {
        "META_NAME": "flowkit_motion.method.rundir:META_FILE",
        "STAGE1_FILE": "flowkit_motion.method.rundir:STAGE1_FILE",
        "STAGE2_FILE": "flowkit_motion.method.rundir:STAGE2_FILE",
        "read_meta": "flowkit_motion.method.rundir:read_meta",
        "load_vqvae": "flowkit_motion.vqvae.train:load_vqvae",
    },
    "flowkit_motion.models.profiles": {
        "PROFILES": "flowkit_motion.vqvae.presets:PRESETS",
        "VQVAEProfile": "flowkit_motion.vqvae.presets:VQVAEPreset",
        "get_profile": "flowkit_motion.vqvae.presets:get_preset",
    },
    "flowkit_motion.models.stage1": {
        "train_config": "flowkit_motion.vqvae.train:preset_train_config",
        "VQVAEProfile": "flowkit_motion.vqvae.presets:VQVAEPreset",
        "get_profile": "flowkit_motion.vqvae.presets:get_preset",
    },
}


class AliasModule(types.ModuleType):
    """A deprecated module name: every attribute lookup is answered by the new module."""

    def __init__(self, name: str, target: str) -> None:
        super().__init__(name, f"Deprecated alias of :mod:`{target}`.")
        self._alias_target = target

    def _target(self) -> types.ModuleType:
        return importlib.import_module(self._alias_target)

    def __getattr__(self, attr: str) -> Any:
        if attr.startswith("__") and attr.endswith("__") and attr not in ("__all__", "__path__"):
            raise AttributeError(attr)
        moved = RENAMED.get(self.__name__, {}).get(attr)
        if moved is not None:
            module, _, name = moved.partition(":")
            return getattr(importlib.import_module(module), name)
        return getattr(self._target(), attr)

    def __dir__(self) -> list[str]:
        return sorted(set(super().__dir__()) | set(dir(self._target())))


class _AliasLoader(importlib.abc.Loader):
    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        return AliasModule(spec.name, MOVED[spec.name])

    def exec_module(self, module: types.ModuleType) -> None:
        target = MOVED[module.__name__]
        # stacklevel 2 names the importing line: warnings skips importlib's own frames
        warnings.warn(f"{module.__name__} is deprecated; import {target} instead", DeprecationWarning, stacklevel=2)
        new = importlib.import_module(target)
        if hasattr(new, "__path__"):
            module.__path__ = []  # a package: its submodules are aliases too, found by name


class AliasFinder(importlib.abc.MetaPathFinder):
    """Finds the old names of :data:`MOVED` (installed once by ``flowkit_motion/__init__``)."""

    def find_spec(
        self, fullname: str, path: Optional[Sequence[str]] = None, target: Optional[types.ModuleType] = None
    ) -> Optional[importlib.machinery.ModuleSpec]:
        if fullname not in MOVED:
            return None
        is_package = any(k.startswith(fullname + ".") for k in MOVED)
        return importlib.machinery.ModuleSpec(fullname, _AliasLoader(), is_package=is_package)


def renamed_attributes(module: str, names: dict[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` serving old attribute names: ``{old: new}`` in the same module.

    Each old name warns DeprecationWarning (once per call site) and returns the new object.
    """

    def __getattr__(attr: str) -> Any:
        if attr in names:
            warnings.warn(
                f"{module}.{attr} is deprecated; use {module}.{names[attr]}", DeprecationWarning, stacklevel=2
            )
            return getattr(sys.modules[module], names[attr])
        raise AttributeError(f"module {module!r} has no attribute {attr!r}")

    return __getattr__


def install() -> None:
    """Put the alias finder on ``sys.meta_path`` (idempotent)."""
    if not any(isinstance(f, AliasFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, AliasFinder())
