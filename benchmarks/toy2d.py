"""2-D toy benchmark runner: ``python benchmarks/toy2d.py [--quick] [--out DIR]``.

Thin wrapper around :mod:`flowkit.bench.toy2d` (also ``flowkit toy2d``); see its
docstring for what is trained, measured and written.
"""

from flowkit.bench.toy2d_cli import main

if __name__ == "__main__":
    raise SystemExit(main())
