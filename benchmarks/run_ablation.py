"""DSDFM's comparisons and ablations on Bandai-Namco-2, resumable (docs/reproduce.md).

    python benchmarks/run_ablation.py --scale cpu-quick              # everything, <= 60 min on 2 idle cores
    python benchmarks/run_ablation.py --scale cpu-quick --only table3,eta
    python benchmarks/run_ablation.py --scale cpu-quick --only time-to-quality   # FID vs training seconds
    python benchmarks/run_ablation.py --scale paper --device cuda    # the paper's sizes
    python benchmarks/run_ablation.py --list                         # row ids and groups

A killed run continues where it stopped (one state file per finished row under
--out/rows). Tables: --out/tables-<scale>.md; JSON: --out/results-<scale>.json;
plots: --out/plots-<scale>/. (--profile is the older spelling of --scale.)
"""

import sys

from flowkit_motion.ablation.runner import main

if __name__ == "__main__":
    sys.exit(main())
