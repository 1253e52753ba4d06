"""Progress lines for output that is not a terminal (CI logs, ``nohup``, pipes).

A tqdm bar redraws one line in place; written to a log it is either absent (the bars
show only on a terminal) or thousands of carriage returns. :class:`Progress` instead
prints a plain line at most every ``every_s`` seconds (10 by default, or the
``FLOWKIT_PROGRESS_EVERY`` environment variable; ``off`` switches the lines off) while a
stage runs, and one at its end, and only when the stage lasts longer than that: a 3-s
stage prints nothing. Each line names the stage, the step, the rate and the ETA::

    [progress] stage 1 (VQ-VAE): step 340/1000 (34%), 2.61 step/s, ETA 4m13s, loss 0.0412

The lines go to stdout (where the commands print their own log) and appear only when
stdout is not a terminal; on a terminal the tqdm bars are the progress display.

Example:
    >>> import io
    >>> out = io.StringIO()
    >>> p = Progress("demo", 3, every_s=0.0, stream=out)
    >>> for _ in range(3):
    ...     p.update(loss=0.5)
    >>> p.close()
    >>> out.getvalue().splitlines()[0].startswith("[progress] demo: step 1/3 (33%)")
    True
"""

from __future__ import annotations

import math
import os
import sys
import time
from typing import Any, Iterable, Iterator, Optional, TextIO

from tqdm.auto import tqdm

ENV_EVERY = "FLOWKIT_PROGRESS_EVERY"
DEFAULT_EVERY_S = 10.0


def interval_s() -> Optional[float]:
    """Seconds between lines from ``FLOWKIT_PROGRESS_EVERY`` (default 10); None for ``off``.

    Example:
        >>> interval_s() is None or interval_s() > 0
        True
    """
    raw = os.environ.get(ENV_EVERY, "").strip().lower()
    if raw in ("off", "none", "no"):
        return None
    if not raw:
        return DEFAULT_EVERY_S
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"{ENV_EVERY} must be a number of seconds or 'off', got {raw!r}") from None
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{ENV_EVERY} must be a number of seconds >= 0 or 'off', got {raw!r}")
    return value


def lines_wanted(progress: Optional[bool] = None, stream: Optional[TextIO] = None) -> bool:
    """Whether progress lines are printed: not switched off, and ``stream`` is no terminal.

    Args:
        progress: the commands' tri-state option: False (``--no-progress``) silences the
            lines too; None and True leave them to the stream's kind.
        stream: where the lines go (default stdout).

    Example:
        >>> lines_wanted(False)
        False
    """
    if progress is False or interval_s() is None:
        return False
    stream = sys.stdout if stream is None else stream
    isatty = getattr(stream, "isatty", None)
    return not (isatty is not None and isatty())


def _clock(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}h{m:02d}m" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


class Progress:
    """Periodic progress lines for one stage of ``total`` steps.

    Args:
        stage: the stage's name as the line shows it (``"stage 2"``, ``"encode latents"``).
        total: number of steps (None: unknown; no percentage or ETA).
        unit: what a step is (``"step"``, ``"batch"``, ``"row"``).
        initial: steps already done (a resumed training); the rate counts only new ones.
        every_s: seconds between lines (default :func:`interval_s`).
        stream: where the lines go (default stdout).
        enabled: print at all (default :func:`lines_wanted` of ``stream``).
    """

    def __init__(
        self,
        stage: str,
        total: Optional[int],
        *,
        unit: str = "step",
        initial: int = 0,
        every_s: Optional[float] = None,
        stream: Optional[TextIO] = None,
        enabled: Optional[bool] = None,
    ) -> None:
        self.stage, self.total, self.unit = stage, total, unit
        self.stream = sys.stdout if stream is None else stream
        every = interval_s() if every_s is None else every_s
        self.enabled = (lines_wanted(None, self.stream) if enabled is None else enabled) and every is not None
        self.every_s = every if every is not None else math.inf
        self.n = self.initial = initial
        self.info: dict[str, Any] = {}
        self.t0 = self._last = time.monotonic()
        self.printed = 0

    def update(self, n: int = 1, **info: Any) -> None:
        """Count ``n`` more steps; ``info`` (e.g. ``loss=0.04``) is shown from now on."""
        self.n += n
        self.info.update(info)
        if self.enabled and time.monotonic() - self._last >= self.every_s:
            self._print()

    def close(self) -> None:
        """The final line, where the stage printed any (it lasted longer than ``every_s``)."""
        if self.enabled and (self.printed or time.monotonic() - self.t0 >= self.every_s):
            self._print(done=True)
        self.enabled = False

    def line(self, done: bool = False) -> str:
        """The text of a progress line now (without printing it)."""
        elapsed = time.monotonic() - self.t0
        rate = (self.n - self.initial) / elapsed if elapsed > 0 else 0.0
        where = f"{self.unit} {self.n}" + (f"/{self.total}" if self.total else "")
        if self.total:
            where += f" ({100.0 * self.n / self.total:.0f}%)"
        parts = [f"[progress] {self.stage}: {where}", f"{rate:.3g} {self.unit}/s"]
        if done:
            parts.append(f"done in {_clock(elapsed)}")
        elif self.total and rate > 0:
            parts.append(f"ETA {_clock((self.total - self.n) / rate)}")
        parts += [f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in self.info.items()]
        return ", ".join(parts)

    def _print(self, done: bool = False) -> None:
        print(self.line(done), file=self.stream, flush=True)
        self._last = time.monotonic()
        self.printed += 1


def track(
    items: Iterable[Any],
    stage: str,
    *,
    total: Optional[int] = None,
    unit: str = "step",
    progress: Optional[bool] = None,
    bar: bool = True,
) -> Iterator[Any]:
    """Iterate ``items`` with progress lines (see :class:`Progress`), and a tqdm bar when
    ``bar`` and ``progress`` is True, or None with stderr a terminal.

    Args:
        items: what to iterate. stage / unit: as for :class:`Progress`.
        total: number of items (default ``len(items)`` where it has one).
        progress: the commands' tri-state option (False: neither bar nor lines).
        bar: False: the lines alone, never a bar (a stage that never had one).

    Example:
        >>> list(track(range(3), "count", progress=False))
        [0, 1, 2]
    """
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    if bar and (progress is True or (progress is None and sys.stderr.isatty())):
        items = tqdm(items, desc=stage, total=total, unit=unit, leave=False)
    lines = Progress(stage, total, unit=unit, enabled=lines_wanted(progress))
    try:
        for item in items:
            yield item
            lines.update()
    finally:
        lines.close()


__all__ = ["Progress", "interval_s", "lines_wanted", "track"]
