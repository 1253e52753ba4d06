"""TOML in and out: reading with :mod:`tomllib`, writing atomically through :mod:`flowkit.fileio`.

One policy for values TOML could hold but a config must not: NaN and infinities are
refused (a NaN learning rate written today is a silent failure tomorrow), as are integers
outside TOML's 64-bit range, non-string keys and values TOML has no type for; each with
an :class:`flowkit.options.OptionError` naming the dotted key. ``None`` means "not set"
and is left out (TOML has no null), so it reads back as the reader's default.

Nested mappings become tables; the text reads back equal to the input (``None`` entries
dropped, tuples read back as lists).

Example:
    >>> from flowkit.tomlio import dumps, loads
    >>> cfg = {"name": "dsdfm", "seed": None, "stage2": {"train": {"lr": 1e-3, "betas": [0.9, 0.99]}}}
    >>> print(dumps(cfg), end="")
    name = "dsdfm"
    <BLANKLINE>
    [stage2.train]
    lr = 0.001
    betas = [0.9, 0.99]
    >>> loads(dumps(cfg))["stage2"]["train"]["lr"]
    0.001
    >>> dumps({"train": {"lr": float("nan")}})
    Traceback (most recent call last):
    ...
    flowkit.options.OptionError: train.lr: nan cannot be written to TOML (NaN and infinities are refused)
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from pathlib import Path
from typing import Any, Mapping, Union

from flowkit.fileio import atomic_write_text
from flowkit.options import OptionError

__all__ = ["dump", "dumps", "load", "loads"]

PathLike = Union[str, "os.PathLike[str]"]

_INT64 = (-(2**63), 2**63 - 1)


def loads(text: str, source: str = "<string>") -> dict[str, Any]:
    """Parse TOML text.

    Args:
        text: the document.
        source: what to name in the error (a file path).

    Returns:
        The document as nested dicts.

    Raises:
        ValueError: ``"{source}: invalid TOML: ..."`` (with tomllib's line and column).
    """
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{source}: invalid TOML: {exc}") from exc


def load(path: PathLike) -> dict[str, Any]:
    """Read a TOML file (UTF-8).

    Raises:
        FileNotFoundError: no such file.
        ValueError: not valid TOML (the message names the file, line and column).
    """
    path = Path(path)
    return loads(path.read_text(encoding="utf-8"), source=str(path))


def _key(key: Any, where: str) -> str:
    if not isinstance(key, str):
        raise OptionError(f"{where or '<top>'}: TOML keys must be strings, got {type(key).__name__} {key!r}", where)
    if key and all(c.isascii() and (c.isalnum() or c in "-_") for c in key):
        return key
    return _string(key)


def _string(text: str) -> str:
    # a JSON string is a TOML basic string, except that TOML also wants DEL escaped
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _value(value: Any, key: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        if not _INT64[0] <= value <= _INT64[1]:
            raise OptionError(f"{key}: {value} is outside TOML's 64-bit integer range", key.rpartition(".")[0], key)
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise OptionError(
                f"{key}: {value!r} cannot be written to TOML (NaN and infinities are refused)",
                key.rpartition(".")[0],
                key.rpartition(".")[2],
            )
        return repr(value)
    if isinstance(value, str):
        return _string(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value(v, f"{key}[{i}]") for i, v in enumerate(value)) + "]"
    raise OptionError(
        f"{key}: cannot write {type(value).__name__} {value!r} to TOML", key.rpartition(".")[0], key.rpartition(".")[2]
    )


def dumps(data: Mapping[str, Any]) -> str:
    """``data`` as TOML text: scalars and arrays, nested mappings as ``[tables]``.

    Args:
        data: a mapping with string keys; ``None`` values are left out.

    Returns:
        The text (ends with a newline); :func:`loads` of it equals ``data`` up to dropped
        ``None`` entries and tuples read back as lists.

    Raises:
        OptionError: a NaN/infinite float, an out-of-range int, a non-string key or a
            value TOML cannot hold; the message starts with the dotted key.
    """
    lines: list[str] = []

    def emit(table: Mapping[str, Any], path: tuple[str, ...]) -> None:
        where = ".".join(path)
        scalars = {k: v for k, v in table.items() if v is not None and not isinstance(v, Mapping)}
        tables = {k: v for k, v in table.items() if isinstance(v, Mapping)}
        header = [_key(p, ".".join(path[:i])) for i, p in enumerate(path)]
        if path and (scalars or not tables):
            lines.append(f"[{'.'.join(header)}]")
        for k, v in scalars.items():
            lines.append(f"{_key(k, where)} = {_value(v, '.'.join(path + (str(k),)))}")
        if scalars or (path and not tables):
            lines.append("")
        for k, v in tables.items():
            _key(k, where)
            emit(v, path + (k,))

    emit(data, ())
    return "\n".join(lines).rstrip("\n") + "\n" if lines else ""


def dump(data: Mapping[str, Any], path: PathLike) -> Path:
    """Write ``data`` as TOML to ``path`` atomically (nothing is written when it is refused).

    Returns:
        The path.

    Raises:
        OptionError: as :func:`dumps`.
    """
    return atomic_write_text(path, dumps(data))
