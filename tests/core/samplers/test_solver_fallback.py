"""exact_ot with a numba that is broken for real: a package of that name shadows the
installed one on ``sys.path`` in a fresh interpreter, and either raises on import or
fails when its "compiler" runs. exact_ot must fall back to scipy with one warning line,
stay exact, and ``flowkit info`` must name the fallback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from flowkit.cli import main
from flowkit.couplers import auction

BROKEN = {
    "import": 'raise ImportError("simulated broken install: libllvmlite missing")\n',
    "compile": textwrap.dedent(
        """
        __version__ = "0.0-broken"

        def njit(*args, **kwargs):
            def decorate(fn):
                def compiled(*a, **k):  # numba compiles on the first call: fail there
                    raise RuntimeError("LLVM ERROR: simulated failure while compiling " + fn.__name__)
                return compiled
            return decorate
        """
    ),
}

SCRIPT = textwrap.dedent(
    """
    import numpy as np, torch, flowkit
    from scipy.optimize import linear_sum_assignment
    from flowkit.cli import main

    g = torch.Generator().manual_seed(0)
    for n, d in ((200, 2), (96, 64)):  # the auction's size and the finish-alone size
        z0, z1 = torch.randn(n, d, generator=g) + 3, torch.randn(n, d, generator=g)
        perm = flowkit.couplers.build("exact_ot").assign(z0, z1).numpy()
        c = torch.cdist(z0.double(), z1.double()).pow(2).numpy()
        r, k = linear_sum_assignment(c)
        assert sorted(perm.tolist()) == list(range(n))
        assert abs(c[np.arange(n), perm].sum() - c[r, k].sum()) <= 1e-9 * c[r, k].sum(), (n, d)
    print("exact: ok")
    main(["info"])
    """
)


@pytest.mark.parametrize("how", sorted(BROKEN))
def test_a_broken_numba_falls_back_to_scipy_with_one_warning_line(tmp_path, how):
    (tmp_path / "numba").mkdir()
    (tmp_path / "numba" / "__init__.py").write_text(BROKEN[how])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert out.returncode == 0, out.stderr
    warnings = [line for line in out.stderr.splitlines() if line.strip()]
    assert len(warnings) == 1, out.stderr
    expected = "ImportError: simulated broken install" if how == "import" else "RuntimeError: LLVM ERROR: simulated"
    assert warnings[0].startswith("flowkit: warning: numba unusable (") and expected in warnings[0]
    assert "falls back to scipy" in warnings[0]
    assert "exact: ok" in out.stdout
    solver = next(line for line in out.stdout.splitlines() if line.startswith("exact_ot_solver"))
    assert "scipy linear_sum_assignment" in solver and expected in solver
    assert any(line.split() == ["compiled_solver", "False"] for line in out.stdout.splitlines())


def test_flowkit_info_names_the_compiled_solver_where_numba_works(capsys):
    assert main(["info", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["compiled_solver"] is auction.available()
    assert data["exact_ot_solver"] == auction.describe()
    if auction.available():  # the default install: numba is a dependency
        assert data["exact_ot_solver"].startswith("compiled auction") and data["numba"] in data["exact_ot_solver"]
