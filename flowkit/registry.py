"""Name -> component registries, extended by third-party plug-ins through entry points.

A :class:`Registry` maps names to factories (usually classes). ``build(name, **options)``
checks the options against the factory's signature (:mod:`flowkit.options`) before calling it, so a typo or a
wrongly typed option fails with a message that names it instead of deep inside a solver.

Plug-ins declare entry points in the group of a registry (``flowkit.couplers``,
``flowkit.drifts``, ``flowkit.samplers``); the entry point's name is the registered name
and its object the factory. They are loaded lazily, on the first look-up, and a plug-in
that fails to import never breaks the registry: it is reported by a warning and by
:meth:`Registry.broken`, and building it raises :class:`PluginError` chained to the
original exception.

Every name table of the two packages is a :class:`Registry` (flowkit's couplers, drifts,
objectives and samplers; flowkit_motion's datasets, evaluators, VQ-VAE presets and
ablation scales), so an unknown name fails the same way everywhere
(:func:`unknown_name`). Built-in entries are registered when their module is imported, so
an entry a user registers joins them and never hides them. Entries are factories by
default; a table of plain values (presets) says ``factories=False``.

Example:
    >>> from flowkit.registry import Registry
    >>> reg = Registry("example.group", "widget")
    >>> @reg.register("double")
    ... class Double:
    ...     def __init__(self, factor: float = 2.0):
    ...         self.factor = factor
    >>> reg.build("double", factor=3).factor
    3
"""

from __future__ import annotations

import difflib
import warnings
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator, TypeVar

import entrypoints

from flowkit.options import check_options as _check_options
from flowkit.options import spec_from

F = TypeVar("F", bound=Callable[..., Any])

BUILTIN = "built-in"


class PluginError(RuntimeError):
    """A plug-in's entry point could not be loaded or registered."""


class UnknownNameError(KeyError, ValueError):
    """A name that a :class:`Registry` does not hold.

    Both a ``KeyError`` (a failed look-up) and a ``ValueError`` (a bad argument value), so
    callers catching either keep working; its text is the message itself (a plain
    ``KeyError`` would print it quoted).
    """

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


def unknown_name(kind: str, name: object, available: Iterable[str]) -> UnknownNameError:
    """The one unknown-name error: the name, the closest valid one and every valid one.

    Args:
        kind: what the names are ("sampler", "dataset", ...).
        name: the name asked for.
        available: the valid names.

    Returns:
        The error to raise.

    Example:
        >>> str(unknown_name("widget", "gaer", ["gear", "wheel"]))
        "unknown widget 'gaer'; did you mean 'gear'? available: gear, wheel"
    """
    names = sorted(available)
    close = difflib.get_close_matches(str(name), names, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ";"
    return UnknownNameError(f"unknown {kind} {name!r}{hint} available: {', '.join(names) or '(none)'}")


@dataclass(frozen=True)
class Discovered:
    """One entry point of a plug-in group, not yet loaded."""

    name: str
    source: str  # "<distribution> <version>"
    load: Callable[[], Any]


def discover_plugins(group: str) -> list[Discovered]:
    """The entry points that installed distributions declare in ``group`` (nothing imported).

    The one place that scans entry points; :class:`Registry` loads what it returns.

    Raises:
        Exception: whatever the metadata scan raises (a malformed metadata file).
    """
    found = []
    for ep in entrypoints.get_group_all(group):
        distro = getattr(ep, "distro", None)
        source = f"{distro.name} {distro.version}" if distro is not None else "unknown distribution"
        found.append(Discovered(ep.name, source, ep.load))
    return found


@dataclass(frozen=True)
class Entry:
    """One registered name: its factory and where it came from."""

    name: str
    factory: Callable[..., Any]
    source: str  # "built-in", or "<distribution> <version>" for a plug-in


@dataclass(frozen=True)
class BrokenPlugin:
    """A plug-in entry point that failed; ``error`` is the original exception."""

    name: str
    source: str
    error: BaseException


class Registry:
    """A registry of named factories for one kind of component.

    It reads as a mapping too: ``registry[name]`` is :meth:`get`, iteration gives the
    names.

    Args:
        group: entry-point group scanned for plug-ins (``None`` disables plug-ins).
        kind: what the entries are ("coupler", "sampler", ...), used in messages.
        factories: entries are callables that :meth:`build` calls (``False``: plain values).
    """

    def __init__(
        self,
        group: str | None,
        kind: str,
        factories: bool = True,
    ) -> None:
        self.group = group
        self.kind = kind
        self.factories = factories
        self._entries: dict[str, Entry] = {}
        self._broken: dict[str, BrokenPlugin] = {}
        self._plugins_loaded = group is None
        self._loading_source: str | None = None

    # -- registration -------------------------------------------------------------
    def register(self, name: str, factory: F | None = None) -> Any:
        """Register ``factory`` under ``name``; usable as ``@registry.register("name")``.

        Raises:
            ValueError: ``name`` is empty or already registered (names are never
                silently replaced: two plug-ins claiming one name is a bug to surface).
        """
        if not isinstance(name, str) or not name:
            raise ValueError(f"{self.kind} name must be a non-empty string, got {name!r}")

        def decorate(obj: F) -> F:
            if self.factories and not callable(obj):
                raise TypeError(f"{self.kind} {name!r}: factory must be callable, got {obj!r}")
            if name in self._entries:
                previous = self._entries[name]
                if previous.factory is obj:
                    return obj  # re-import of the same module: harmless
                raise ValueError(
                    f"{self.kind} {name!r} is already registered (from {previous.source}); choose another name"
                )
            self._entries[name] = Entry(name, obj, self._loading_source or BUILTIN)
            return obj

        return decorate if factory is None else decorate(factory)

    # -- plug-ins ---------------------------------------------------------------
    def _load_plugins(self) -> None:
        if self._plugins_loaded:
            return
        self._plugins_loaded = True  # set first: a plug-in may look names up while loading
        try:
            eps = discover_plugins(self.group)
        except Exception as exc:  # a malformed metadata file must not break built-ins
            warnings.warn(f"flowkit: could not scan entry points {self.group!r}: {exc}", stacklevel=3)
            return
        for ep in eps:
            source = ep.source
            self._loading_source = source
            try:
                obj = ep.load()
                # register() accepts the very object already registered (a module that
                # registered itself on import) and refuses a different one: a plug-in
                # claiming a built-in's name is reported as broken, never silently dropped.
                self.register(ep.name, obj)
            except Exception as exc:
                self._broken[ep.name] = BrokenPlugin(ep.name, source, exc)
                warnings.warn(
                    f"flowkit: {self.kind} plug-in {ep.name!r} from {source} failed to load: "
                    f"{type(exc).__name__}: {exc}",
                    stacklevel=3,
                )
            finally:
                self._loading_source = None

    # -- look-up ----------------------------------------------------------------
    def names(self) -> list[str]:
        """Sorted names that can be built (broken plug-ins excluded; see :meth:`broken`)."""
        self._load_plugins()
        return sorted(self._entries)

    def entries(self) -> list[Entry]:
        self._load_plugins()
        return [self._entries[n] for n in sorted(self._entries)]

    def broken(self) -> list[BrokenPlugin]:
        """Plug-ins that failed to load, with their errors."""
        self._load_plugins()
        return [self._broken[n] for n in sorted(self._broken)]

    def __contains__(self, name: object) -> bool:
        self._load_plugins()
        return name in self._entries

    def __getitem__(self, name: str) -> Any:
        return self.get(name)

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        return len(self.names())

    def get(self, name: str) -> Any:
        """The factory (or value) registered as ``name``.

        Raises:
            PluginError: ``name`` is a plug-in that failed to load (original error chained).
            UnknownNameError: unknown name (a ``KeyError`` and a ``ValueError``); the
                message lists the names and the closest match (:func:`unknown_name`).
        """
        self._load_plugins()
        if name in self._entries:
            return self._entries[name].factory
        if name in self._broken:
            bad = self._broken[name]
            raise PluginError(
                f"{self.kind} {name!r} from {bad.source} failed to load: {type(bad.error).__name__}: {bad.error}"
            ) from bad.error
        raise unknown_name(self.kind, name, self._entries)

    def build(self, name: str, **options: Any) -> Any:
        """Build ``name`` with ``options`` after checking them against its signature.

        Raises:
            KeyError: unknown name.
            flowkit.options.OptionError: an unknown or missing option, or one whose
                type contradicts the factory's annotation (named in the message; a
                ``TypeError`` and a ``ValueError``).
        """
        factory = self.get(name)
        if not self.factories:
            raise TypeError(f"{self.kind} entries are values, not factories: use get({name!r})")
        _check_options(options, spec_from(factory), where=f"{self.kind} {name!r}")
        return factory(**options)
