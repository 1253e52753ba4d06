"""The one option checker: keyword options against a spec, with messages that name them.

A spec (:class:`OptionSpec`) lists the options a component takes, their annotations,
their defaults and which are required. :func:`spec_from` builds one from

* a callable or a class (its signature; a class's ``__init__``),
* a dataclass (its ``init`` fields),
* an explicit mapping ``{name: annotation}`` plus ``defaults`` / ``required`` (for a set
  of options that no single function takes, so no fake signature is needed).

String annotations (``from __future__ import annotations``) are resolved in the module
that DEFINES the callable or dataclass, or in ``module`` for a mapping, so ``Literal``
and ``Optional`` keep being checked wherever the check runs.

:func:`check_options` refuses, with one :class:`OptionError` (a ``TypeError`` AND a
``ValueError``, so callers catching either keep working), the first of: an unknown option
(with the closest valid name and the valid list), a value that contradicts a simple
annotation (``int``, ``float`` (an ``int`` is accepted), ``bool``, ``str``,
``Literal[...]``, ``Optional[...]``/unions, tuples and lists of those; anything richer is
left to the component), a missing required option. Every message starts with the
location ``where`` (e.g. ``stage2.train``) and names the option.

Example:
    >>> from typing import Literal, Optional
    >>> from flowkit.options import OptionError, check_options, spec_from
    >>> def make(steps: int = 10, mode: Literal["ode", "sde"] = "ode", eta: Optional[float] = None): ...
    >>> check_options({"steps": 5, "eta": 1}, spec_from(make), where="sampler")
    >>> try:
    ...     check_options({"stesp": 5}, spec_from(make), where="sampler")
    ... except OptionError as err:
    ...     print(err)
    sampler: unknown option 'stesp' (did you mean 'steps'?); valid options: eta, mode, steps
    >>> spec = spec_from({"lr": float, "epochs": "Optional[int]"}, required=["lr"])
    >>> try:
    ...     check_options({"epochs": 2.5, "lr": 1e-3}, spec, where="stage2.train")
    ... except OptionError as err:
    ...     print(err, "|", err.option)
    stage2.train: option 'epochs' must be int or None, got float 2.5 | epochs
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
import sys
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Optional, Union

__all__ = ["OptionError", "OptionSpec", "check_options", "check_value", "describe", "spec_from"]


class OptionError(TypeError, ValueError):
    """A bad option: unknown, missing, or of the wrong type/value.

    Attributes:
        where: the location prefix of the message (e.g. ``"stage2.train"``).
        option: the option's name (``None`` when several are named).
    """

    def __init__(self, message: str, where: str = "", option: Optional[str] = None) -> None:
        super().__init__(message)
        self.where = where
        self.option = option


_NO_DEFAULT = inspect.Parameter.empty


@dataclass(frozen=True)
class OptionSpec:
    """The options a component takes.

    Attributes:
        annotations: option name -> resolved annotation (``typing.Any`` = unchecked).
        defaults: option name -> default value (options without one are absent).
        required: names that must be given.
        open: further, unlisted options are accepted (a ``**kwargs`` factory).
    """

    annotations: Mapping[str, Any]
    defaults: Mapping[str, Any] = field(default_factory=dict)
    required: frozenset[str] = frozenset()
    open: bool = False

    def names(self) -> list[str]:
        """The listed option names, sorted."""
        return sorted(self.annotations)

    def only(self, *names: str) -> "OptionSpec":
        """The spec restricted to ``names`` (closed: other options become unknown)."""
        return self._keep([n for n in names if n in self.annotations], open_=False)

    def without(self, *names: str) -> "OptionSpec":
        """The spec less ``names`` (e.g. the arguments a caller fills itself).

        Example:
            >>> def train(model, data, lr: float = 1e-3, epochs: int = 1): ...
            >>> spec_from(train).without("model", "data").names(), spec_from(train).without("model", "data").required
            (['epochs', 'lr'], frozenset())
        """
        return self._keep([n for n in self.annotations if n not in names], open_=self.open)

    def merge(self, other: Any) -> "OptionSpec":
        """Both specs' options; ``other`` (anything :func:`spec_from` takes) wins on a shared name.

        Example:
            >>> from dataclasses import dataclass
            >>> @dataclass
            ... class Cfg:
            ...     lr: float = 1e-3
            ...     epochs: int = 10
            >>> def train(epochs: "int | None" = None, windows: int = 8): ...
            >>> spec = spec_from(Cfg).merge(spec_from(train).only("epochs", "windows"))
            >>> spec.names(), spec.defaults["epochs"]
            (['epochs', 'lr', 'windows'], None)
        """
        other = spec_from(other)
        annotations = {**self.annotations, **other.annotations}
        defaults = {k: v for k, v in self.defaults.items() if k not in other.annotations} | dict(other.defaults)
        required = (self.required - set(other.annotations)) | other.required
        return OptionSpec(annotations, defaults, frozenset(required), self.open or other.open)

    def _keep(self, names: list[str], open_: bool) -> "OptionSpec":
        keep = set(names)
        return OptionSpec(
            {k: v for k, v in self.annotations.items() if k in keep},
            {k: v for k, v in self.defaults.items() if k in keep},
            frozenset(self.required & keep),
            open_,
        )


def _module_namespace(obj: Any) -> dict[str, Any]:
    module = sys.modules.get(getattr(obj, "__module__", None) or "")
    return dict(vars(module)) if module is not None else {}


def _resolve(annotation: Any, namespace: Mapping[str, Any]) -> Any:
    """A string annotation evaluated in ``namespace`` (typing names available); Any if it fails."""
    scope = {**vars(typing), **dict(namespace)}
    for _ in range(2):  # a quoted annotation under ``from __future__ import annotations`` is a string twice
        if not isinstance(annotation, str):
            return annotation
        try:
            annotation = eval(annotation, scope)  # noqa: S307 (annotations are code of the component)
        except Exception:
            return Any  # e.g. a name imported only under TYPE_CHECKING: a rich type, unchecked
    return Any if isinstance(annotation, str) else annotation


def _hints(target: Any, raw: Mapping[str, Any], namespace: Mapping[str, Any]) -> dict[str, Any]:
    try:
        return dict(typing.get_type_hints(target))
    except Exception:
        # one unresolvable annotation must not switch off the check of all the others
        return {k: _resolve(v, namespace) for k, v in raw.items()}


def spec_from(
    obj: Any,
    *,
    defaults: Optional[Mapping[str, Any]] = None,
    required: Optional[Iterable[str]] = None,
    module: Optional[str] = None,
) -> OptionSpec:
    """The :class:`OptionSpec` of a callable, a class, a dataclass or a mapping.

    Args:
        obj: an :class:`OptionSpec` (returned as is), a dataclass (its ``init`` fields), a
            class (its ``__init__``), any callable (its signature), or a mapping
            ``{name: annotation}``.
        defaults: for a mapping: the defaults of some options.
        required: for a mapping: the options that must be given (default: none).
        module: for a mapping: the module whose names resolve string annotations
            (``typing``'s names are always available).

    Returns:
        The spec. A callable without an inspectable signature (a C builtin) gives an open
        spec: the call itself then reports bad options.

    Raises:
        TypeError: ``obj`` is none of the above, or ``defaults``/``required`` were given
            for something other than a mapping.
    """
    if isinstance(obj, OptionSpec):
        return obj
    if isinstance(obj, Mapping):
        namespace = dict(vars(sys.modules[module])) if module else {}
        annotations = {str(k): _resolve(v, namespace) for k, v in obj.items()}
        return OptionSpec(annotations, dict(defaults or {}), frozenset(required or ()), False)
    if defaults is not None or required is not None:
        raise TypeError("spec_from: defaults/required apply to a mapping spec only")
    if dataclasses.is_dataclass(obj) and isinstance(obj, type):
        fields = [f for f in dataclasses.fields(obj) if f.init]
        hints = _hints(obj, {f.name: f.type for f in fields}, _module_namespace(obj))
        annotations = {f.name: hints.get(f.name, Any) for f in fields}
        found = {}
        for f in fields:
            if f.default is not dataclasses.MISSING:
                found[f.name] = f.default
            elif f.default_factory is not dataclasses.MISSING:
                found[f.name] = f.default_factory()
        return OptionSpec(annotations, found, frozenset(set(annotations) - set(found)), False)
    if not callable(obj):
        raise TypeError(f"spec_from: expected a callable, a dataclass or a mapping, got {type(obj).__name__}")
    target = obj.__init__ if inspect.isclass(obj) else obj
    try:
        sig = inspect.signature(target)
    except (TypeError, ValueError):
        return OptionSpec({}, {}, frozenset(), True)
    params = [p for name, p in sig.parameters.items() if not (name == "self" and inspect.isclass(obj))]
    keywordable = [p for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    raw = {p.name: p.annotation for p in keywordable if p.annotation is not _NO_DEFAULT}
    hints = _hints(target, raw, _module_namespace(target))
    annotations = {p.name: hints.get(p.name, Any) for p in keywordable}
    found = {p.name: p.default for p in keywordable if p.default is not _NO_DEFAULT}
    takes_any = any(p.kind is p.VAR_KEYWORD for p in params)
    return OptionSpec(annotations, found, frozenset(set(annotations) - set(found)), takes_any)


def check_options(options: Mapping[str, Any], spec: Any, where: str = "") -> None:
    """Refuse unknown, wrongly typed or missing options (first problem found).

    Args:
        options: option name -> value.
        spec: an :class:`OptionSpec`, or anything :func:`spec_from` accepts.
        where: location prefix of the messages (``"stage2.train"``, ``"sampler 'euler'"``).

    Raises:
        OptionError: naming the option (``err.option``) after ``where``.
    """
    spec = spec_from(spec)
    prefix = f"{where}: " if where else ""
    for key in options:
        if key not in spec.annotations and not spec.open:
            valid = ", ".join(spec.names()) or "(none)"
            close = difflib.get_close_matches(str(key), spec.names(), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise OptionError(f"{prefix}unknown option {key!r}{hint}; valid options: {valid}", where, str(key))
    for key, value in options.items():
        if key in spec.annotations:
            check_value(value, spec.annotations[key], key, where)
    missing = sorted(spec.required - set(options))
    if missing:
        raise OptionError(
            f"{prefix}needs option(s) {', '.join(repr(m) for m in missing)}",
            where,
            missing[0] if len(missing) == 1 else None,
        )


def check_value(value: Any, annotation: Any, option: str, where: str = "") -> None:
    """Refuse ``value`` when it contradicts the simple ``annotation`` of ``option``.

    Raises:
        OptionError: ``"{where}: option {option!r} must be ..., got ..."``.
    """
    if not _matches(value, annotation):
        prefix = f"{where}: " if where else ""
        raise OptionError(
            f"{prefix}option {option!r} must be {describe(annotation)}, got {type(value).__name__} {value!r}",
            where,
            option,
        )


def _is_union(origin: Any) -> bool:
    return origin is Union or origin is types.UnionType


def _matches(value: Any, hint: Any) -> bool:
    """True unless ``hint`` is a simple annotation that ``value`` violates."""
    origin = typing.get_origin(hint)
    if _is_union(origin):
        return any(_matches(value, h) for h in typing.get_args(hint))
    if hint is type(None) or hint is None:
        return value is None
    if origin is typing.Literal:
        return any(value == a and type(value) is type(a) for a in typing.get_args(hint))
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    if origin in (tuple, list):
        # config files have arrays only, so a list is a fine tuple and vice versa
        if not isinstance(value, (tuple, list)):
            return False
        args = typing.get_args(hint)
        if not args:
            return True
        if origin is list or (len(args) == 2 and args[1] is Ellipsis):
            return all(_matches(v, args[0]) for v in value)
        return len(value) == len(args) and all(_matches(v, a) for v, a in zip(value, args))
    if hint in (tuple, list):
        return isinstance(value, (tuple, list))
    if hint is dict or origin is dict:
        return isinstance(value, Mapping)
    return True  # rich annotations (tensors, callables, protocols): the component checks them


def describe(annotation: Any) -> str:
    """Human wording of an annotation: ``int or None``, ``one of 'a', 'b'``, ``tuple of (float, float)``."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if _is_union(origin):
        return " or ".join(describe(h) for h in args)
    if annotation is type(None) or annotation is None:
        return "None"
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin in (tuple, list) and args:
        if origin is list or (len(args) == 2 and args[1] is Ellipsis):
            return f"a {origin.__name__} of {describe(args[0])}"
        return f"a {origin.__name__} of ({', '.join(describe(a) for a in args)})"
    return getattr(annotation, "__name__", str(annotation))
