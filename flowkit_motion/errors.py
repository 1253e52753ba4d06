"""Exceptions of flowkit_motion that the CLI reports as one line (no traceback)."""


class RunInterrupted(RuntimeError):
    """Training stopped on SIGINT/SIGTERM before a stage finished; the run folder is left
    incomplete (no ``"complete": true`` in meta.json) so nothing mistakes it for a trained run."""
