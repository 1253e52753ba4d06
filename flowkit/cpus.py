"""How many CPU cores a job may use now: one rule for every ``auto`` thread or worker choice.

Extra torch threads speed up the larger matrix products on an idle machine (a stage-1
VQ-VAE step runs 1.56x faster with 2 threads than with 1 on 2 idle cores) but slow down
badly when other processes hold the cores, because the threads spin-wait for each other.
So ``auto`` looks at what is idle when the job starts: the CPU time the kernel counted as
idle over a short interval (``/proc/stat``, Linux), or ``cores - 1-minute load average``
where that file does not exist. The load average lags by a minute (a ``pip install`` just
before would make a free machine look busy); the interval does not.

Example:
    >>> resolve_threads(3)
    (3, 'asked for')
    >>> resolve_threads("auto")[0] >= 1
    True
"""

from __future__ import annotations

import os
import time
from typing import Optional, Union

__all__ = ["idle_cores", "resolve_threads", "usable_cores"]


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def _cpu_times() -> Optional[tuple[float, float, int]]:
    """(idle + iowait jiffies, total jiffies, number of cpus) from /proc/stat, or None."""
    try:
        with open("/proc/stat") as f:
            lines = f.read().splitlines()
    except OSError:
        return None
    fields = [float(x) for x in lines[0].split()[1:]]
    n_cpus = sum(1 for line in lines if line.startswith("cpu") and line[3:4].isdigit())
    # user nice system idle iowait irq softirq steal (guest time is already inside user)
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0.0)
    return idle, sum(fields[:8]), max(1, n_cpus)


def idle_cores(interval: float = 0.25) -> tuple[float, str]:
    """``(cores idle now, how it was measured)``, at most :func:`usable_cores`.

    Args:
        interval: seconds over which /proc/stat's idle time is counted.

    Returns:
        A float in ``[0, usable_cores()]`` and a short description for logs.

    Example:
        >>> 0.0 <= idle_cores(0.05)[0] <= usable_cores()
        True
    """
    cores = usable_cores()
    before = _cpu_times()
    if before is not None:
        time.sleep(interval)
        after = _cpu_times()
        total = after[1] - before[1]
        if total > 0:
            idle = (after[0] - before[0]) / total * after[2]
            idle = min(float(cores), max(0.0, idle))
            return idle, f"{idle:.1f} of {cores} usable cores idle over {interval:g} s"
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float(cores)
    idle = min(float(cores), max(0.0, cores - load))
    return idle, f"{cores} usable cores, load average {load:.2f}"


def resolve_threads(value: Union[int, str], name: str = "threads") -> tuple[int, str]:
    """``(torch threads, why)`` for a ``--threads`` value: a positive int, or ``"auto"``
    (the idle cores, rounded, at least 1). ``name`` is what an error message calls the value.

    Raises:
        ValueError: a value that is neither ``"auto"`` nor an integer >= 1, named in the message.

    Example:
        >>> resolve_threads("2")
        (2, 'asked for')
    """
    if isinstance(value, str) and value.strip().lower() == "auto":
        idle, why = idle_cores()
        return max(1, min(usable_cores(), int(idle + 0.5))), f"auto: {why}"
    try:
        n = int(value)
    except (TypeError, ValueError):
        n = 0
    if n < 1 or (isinstance(value, float) and value != n):
        raise ValueError(f"{name} must be 'auto' or an integer >= 1, got {value!r}")
    return n, "asked for"
