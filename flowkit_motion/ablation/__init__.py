"""The DSDFM ablation behind ``benchmarks/run_ablation.py`` (see docs/reproduce.md).

- :mod:`~flowkit_motion.ablation.spec`: profiles (tiny / cpu-quick / paper), the stage-2
  trainings sharing one latent space, and the measurement rows (``--only`` selection).
- :mod:`~flowkit_motion.ablation.measure`: training on demand, timing, evaluation, the
  DivSDE displacement over DerODE alone.
- :mod:`~flowkit_motion.ablation.state`: one atomic JSON state file per finished row.
- :mod:`~flowkit_motion.ablation.report`: Markdown tables, ratios, PNG plots.
- :mod:`~flowkit_motion.ablation.runner`: :func:`run_ablation` and the CLI :func:`main`.

Example:
    >>> from flowkit_motion.ablation import run_ablation
    >>> run_ablation("tiny", "out/ablation-tiny", only="eta")   # doctest: +SKIP
"""

from flowkit_motion.ablation.runner import main, run_ablation
from flowkit_motion.ablation.spec import SCALES, build_plan, select_rows

__all__ = ["SCALES", "build_plan", "main", "run_ablation", "select_rows"]
