"""Exceptions of flowkit_motion that the CLI reports as one line (no traceback)."""

from flowkit.cli_errors import Interrupted


class RunInterrupted(Interrupted):
    """Training stopped on SIGINT/SIGTERM before a stage finished; the run folder is left
    incomplete (no ``"complete": true`` in meta.json) so nothing mistakes it for a trained run,
    and ``--resume`` continues it. ``signum`` is the signal (exit code 128 + signum)."""
