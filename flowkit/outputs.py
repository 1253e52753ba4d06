"""Outputs never replace what exists unless asked: one rule for every command that writes.

A command checks each output before it does any work:

- :func:`check_output_file`: an existing file is refused unless ``overwrite`` (the
  write itself goes through :func:`flowkit.fileio.atomic_path`);
- :func:`check_output_folder`: a non-empty folder is refused unless ``overwrite``, and
  even then only when every entry is one the writer makes (``owns``): ``--overwrite``
  never deletes a file the command did not write;
- :func:`write_folder` writes a set of files (BVH files, a packed model) into a hidden
  temporary folder beside the target and renames it into place when the set is complete,
  so an interrupted set never looks complete: the target holds the old set or the new
  one, never a mix.

Example:
    >>> import tempfile, pathlib
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "samples.npz"
    >>> check_output_file(out, overwrite=False)
    >>> _ = out.write_bytes(b"x")
    >>> try:
    ...     check_output_file(out, overwrite=False)
    ... except OutputExistsError as exc:
    ...     print("pass --overwrite" in str(exc))
    True
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator, Optional, Union

from flowkit.cli_errors import UsageError

PathLike = Union[str, "os.PathLike[str]"]
Owns = Callable[[Path], bool]

__all__ = [
    "OutputExistsError",
    "add_overwrite_argument",
    "check_output_file",
    "check_output_folder",
    "clear_owned",
    "foreign_entries",
    "write_folder",
]


class OutputExistsError(UsageError):
    """An output that exists and may not be replaced (exit 2; the message says how to go on)."""


def add_overwrite_argument(parser: Any, what: str = "existing output files and folders", *aliases: str) -> None:
    """Add ``--overwrite`` to an argparse parser (``args.overwrite``).

    Args:
        parser: the argparse parser.
        what: what the flag replaces, for the help text.
        aliases: older spellings of the same flag (``"--force"``), same meaning.
    """
    parser.add_argument(
        "--overwrite", *aliases, dest="overwrite", action="store_true", help=f"replace {what} (refused by default)"
    )


def check_output_file(path: PathLike, overwrite: bool, option: str = "--out") -> None:
    """Refuse to write the file ``path`` over an existing one unless ``overwrite``.

    Raises:
        OutputExistsError: ``path`` exists (and not ``overwrite``), or is a folder.
    """
    path = Path(path)
    if path.is_dir():
        raise OutputExistsError(f"{option} {path} is a folder; give a file name")
    if (path.exists() or path.is_symlink()) and not overwrite:
        raise OutputExistsError(f"{option} {path} exists; pass --overwrite to replace it, or choose another {option}")


def foreign_entries(folder: PathLike, owns: Owns) -> list[str]:
    """Names of the entries of ``folder`` that ``owns`` does not accept, sorted."""
    return sorted(p.name for p in Path(folder).iterdir() if not owns(p))


def _listing(names: list[str], limit: int = 5) -> str:
    shown = ", ".join(names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def check_output_folder(path: PathLike, overwrite: bool, owns: Owns, option: str = "--out", what: str = "") -> None:
    """Refuse a non-empty output folder unless ``overwrite`` and every entry is the writer's.

    Args:
        path: the folder (missing or empty: fine).
        overwrite: the caller was asked to replace what is there.
        owns: True for an entry (a Path) the writer makes, e.g. ``*.bvh`` files.
        option: the command-line option, for messages.
        what: what the writer makes (e.g. "BVH files"), for messages.

    Raises:
        OutputExistsError: ``path`` is a file; or it holds entries and not ``overwrite``;
            or ``overwrite`` and some entry is not the writer's (the first ones named).
    """
    path = Path(path)
    if not path.exists():
        return
    if not path.is_dir():
        raise OutputExistsError(f"{option} {path} is a file, not a folder")
    entries = list(path.iterdir())
    if not entries:
        return
    if not overwrite:
        raise OutputExistsError(
            f"{option} {path} is not empty; pass --overwrite to replace its {what or 'contents'}, or choose "
            f"another {option}"
        )
    foreign = foreign_entries(path, owns)
    if foreign:
        raise OutputExistsError(
            f"{option} {path}: refusing to overwrite, it holds {_listing(foreign)}, which this command does not "
            f"write{f' (it writes {what})' if what else ''}; move them or choose another {option}"
        )


def clear_owned(folder: PathLike, owns: Owns, keep: Callable[[Path], bool] = lambda p: False) -> list[str]:
    """Delete the entries of ``folder`` that ``owns`` accepts, after checking there is no other.

    Args:
        folder: the folder.
        owns: True for an entry the writer makes.
        keep: True for an entry to leave in place (e.g. the lock of the process writing).

    Returns:
        The names deleted.

    Raises:
        OutputExistsError: an entry ``owns`` does not accept (nothing is deleted).
    """
    folder = Path(folder)
    foreign = foreign_entries(folder, owns)
    if foreign:
        raise OutputExistsError(
            f"refusing to clear {folder}: it holds {_listing(foreign)}, which it would not hold if only this "
            "project had written it; move them or choose another folder"
        )
    deleted = []
    for p in sorted(folder.iterdir()):
        if keep(p):
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()
        deleted.append(p.name)
    return deleted


@contextlib.contextmanager
def write_folder(
    path: PathLike, overwrite: bool = False, owns: Optional[Owns] = None, option: str = "--out", what: str = ""
) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; on success it replaces ``path`` as a whole.

    Args:
        path: the output folder.
        overwrite / owns / option / what: as for :func:`check_output_folder` (checked
            first); ``owns`` None accepts nothing, so a non-empty ``path`` is refused.

    Yields:
        The temporary folder (hidden, ``.NAME.partial-PID-*``), to be filled. On an
        exception it is removed; a writer killed with SIGKILL leaves it (named partial)
        and an untouched ``path``.
    """
    path = Path(path)
    check_output_folder(path, overwrite, owns or (lambda p: False), option, what)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.partial-{os.getpid()}-"))
    except OSError as exc:  # e.g. a read-only parent: name the target, not the temporary name
        raise type(exc)(exc.errno, exc.strerror or str(exc), str(path)) from exc
    try:
        yield tmp
        tmp.chmod(0o755)  # mkdtemp makes it private; outputs are shared like any other file
        old = None
        if path.exists():
            old = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.old-{os.getpid()}-"))
            os.replace(path, old / path.name)
        try:
            os.replace(tmp, path)
        except BaseException:
            if old is not None:
                os.replace(old / path.name, path)
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
