"""``metrics.csv`` in a run folder: one row per logged step (losses, learning rate, speed).

The header is written once, when the file is created. Each row goes out in one write
followed by a flush, so a kill leaves at most one torn last line; opening the file again
drops that line and every row past the step the run resumes from, so a resumed run never
repeats a step. A metric first seen after the header was written widens the header (the
file is rewritten atomically once).

Example:
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "metrics.csv"
    >>> log = MetricsCSV(path, last_step=0)
    >>> log.write({"step": 1, "lr": 0.001, "loss": 0.5}); log.write({"step": 2, "lr": 0.001, "loss": 0.25})
    >>> log.close()
    >>> print(path.read_text(), end="")
    step,lr,loss
    1,0.001,0.5
    2,0.001,0.25
    >>> MetricsCSV(path, last_step=1).close()  # resuming from step 1: step 2 is logged again
    >>> print(path.read_text(), end="")
    step,lr,loss
    1,0.001,0.5
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any, Dict, List, Optional, Union

from flowkit.fileio import atomic_write_text

__all__ = ["MetricsCSV", "read_metrics_csv"]


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    return str(value)


def _line(cells: List[str]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(cells)
    return buf.getvalue()


def read_metrics_csv(path: Union[str, Path]) -> Dict[str, List[float]]:
    """Columns of a ``metrics.csv`` as float lists (empty cells are NaN; a torn last line is skipped).

    Raises:
        FileNotFoundError: no such file. ValueError: a row or cell that is not numeric (file and line named).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such metrics file")
    text = path.read_text(encoding="utf-8")
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]  # a kill mid-write
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        return {}
    header, cols = rows[0], {name: [] for name in rows[0]}
    for n, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise ValueError(f"{path}: line {n}: {len(row)} cells, the header has {len(header)}")
        for name, cell in zip(header, row):
            try:
                cols[name].append(float(cell) if cell != "" else math.nan)
            except ValueError:
                raise ValueError(f"{path}: line {n}: column {name!r}: {cell!r} is not a number") from None
    return cols


class MetricsCSV:
    """Appends logged records to ``path`` as CSV rows.

    Args:
        path: the CSV file (created with its header on the first record).
        last_step: the step training (re)starts from; rows logged after it are dropped.
    """

    def __init__(self, path: Union[str, Path], last_step: int) -> None:
        self.path = Path(path)
        self.columns: Optional[List[str]] = None
        self._rows: List[List[str]] = []
        if self.path.exists():
            text = self.path.read_text(encoding="utf-8")
            complete = text[: text.rfind("\n") + 1] if not text.endswith("\n") else text
            rows = list(csv.reader(io.StringIO(complete)))
            if rows:
                self.columns = rows[0]
                step_col = self.columns.index("step") if "step" in self.columns else None
                self._rows = [
                    r
                    for r in rows[1:]
                    if len(r) == len(self.columns) and (step_col is None or _step(r[step_col]) <= last_step)
                ]
            rewritten = self._render()
            if rewritten != text:
                atomic_write_text(self.path, rewritten)
        self._file = None

    def _render(self) -> str:
        if self.columns is None:
            return ""
        return _line(self.columns) + "".join(_line(r) for r in self._rows)

    def write(self, record: Dict[str, Any]) -> None:
        """Append one record (keys = columns); a new key widens the header."""
        keys = list(record)
        if self.columns is None:
            self.columns = keys
            self._append(_line(self.columns))
        elif any(k not in self.columns for k in keys):
            self.close()
            extra = [k for k in keys if k not in self.columns]
            self._rows = [r + [""] * len(extra) for r in self._rows]
            self.columns = self.columns + extra
            atomic_write_text(self.path, self._render())
        row = [_cell(record.get(c)) for c in self.columns]
        self._rows.append(row)
        self._append(_line(row))

    def _append(self, text: str) -> None:
        if self._file is None:
            self._file = open(self.path, "a", encoding="utf-8", newline="")
        self._file.write(text)
        self._file.flush()

    def close(self) -> None:
        """Close the file (writing again reopens it)."""
        if self._file is not None:
            self._file.close()
            self._file = None


def _step(cell: str) -> float:
    try:
        return float(cell)
    except ValueError:
        return math.inf  # an unreadable step cannot be trusted to precede the resume point
