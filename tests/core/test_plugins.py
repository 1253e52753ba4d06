"""Plug-in discovery through entry points, broken plug-ins, the example Heun plug-in, `flowkit list`.

Most tests build a distribution by hand in a temporary folder (a ``*.dist-info`` with
``METADATA`` and ``entry_points.txt`` next to its module, which is all that the
``entrypoints`` package reads) and put the folder on ``sys.path`` for one test, with a
fresh :class:`Registry`, so the environment is never altered. One slow test really
pip-installs ``examples/flowkit-plugin-example`` (into a throw-away virtual environment
layered over this one) and builds its sampler by name in a new interpreter.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import site
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import pytest
import torch

import flowkit
from flowkit.cli import collect, format_listing, main
from flowkit.registry import BUILTIN, PluginError, Registry

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "flowkit-plugin-example"


def make_dist(
    folder: Path, dist: str, version: str, entry_points: dict[str, dict[str, str]], modules: dict[str, str]
) -> Path:
    """Write an installed-looking distribution (dist-info + modules) under ``folder``."""
    info = folder / f"{dist.replace('-', '_')}-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    lines = []
    for group, eps in entry_points.items():
        lines.append(f"[{group}]")
        lines += [f"{name} = {target}" for name, target in eps.items()]
    (info / "entry_points.txt").write_text("\n".join(lines) + "\n")
    for mod, source in modules.items():
        (folder / f"{mod}.py").write_text(textwrap.dedent(source))
    return folder


@pytest.fixture
def plugin_path(tmp_path, monkeypatch):
    """A folder on sys.path for generated distributions; their modules are unloaded afterwards."""
    monkeypatch.syspath_prepend(str(tmp_path))
    before = set(sys.modules)
    yield tmp_path
    for name in set(sys.modules) - before:
        if name.startswith("fk_test_"):
            del sys.modules[name]


GOOD = """
    from flowkit.samplers.base import Sampler

    class Midpoint(Sampler):
        def __init__(self, steps: int = 4) -> None:
            self.steps = steps

        def step(self, ctx, z, t, t_next):
            dt = t - t_next
            return z - dt * ctx.model(z - 0.5 * dt * ctx.model(z, t), t - 0.5 * dt)
"""


def test_plugin_discovered_lazily_and_built_by_name(plugin_path):
    make_dist(
        plugin_path,
        "fk-test-good",
        "1.2.3",
        {"flowkit.samplers": {"midpoint": "fk_test_good:Midpoint"}},
        {"fk_test_good": GOOD},
    )
    reg = Registry("flowkit.samplers", "sampler")
    assert "fk_test_good" not in sys.modules  # nothing imported before the first look-up
    assert reg.names() == ["midpoint"]
    (entry,) = reg.entries()
    assert entry.source == "fk_test_good 1.2.3"  # the distribution named by its dist-info
    sampler = reg.build("midpoint", steps=8)
    out = sampler.sample(lambda z, t, cond=None: -z, torch.ones(2, 1))
    torch.testing.assert_close(out, torch.full((2, 1), (1 + 1 / 8 + 1 / 128) ** 8))
    with pytest.raises(TypeError, match="'step'.*did you mean 'steps'"):
        reg.build("midpoint", step=3)


def test_broken_plugin_reported_not_fatal(plugin_path):
    make_dist(
        plugin_path,
        "fk-test-broken",
        "0.1",
        {
            "flowkit.samplers": {
                "exploder": "fk_test_broken:Thing",
                "ghost": "fk_test_good2:Missing",
                "fine": "fk_test_good2:Midpoint",
            }
        },
        {"fk_test_broken": "raise RuntimeError('boom on import')\n", "fk_test_good2": GOOD},
    )
    reg = Registry("flowkit.samplers", "sampler")
    reg.register("builtin_one", lambda: None)
    with pytest.warns(UserWarning) as record:
        names = reg.names()
    assert names == ["builtin_one", "fine"]  # built-ins and healthy plug-ins survive
    messages = [str(w.message) for w in record]
    assert any(
        "'exploder'" in m and "fk_test_broken 0.1" in m and "RuntimeError: boom on import" in m for m in messages
    )
    assert any("'ghost'" in m and "AttributeError" in m for m in messages)
    assert [b.name for b in reg.broken()] == ["exploder", "ghost"]
    with pytest.raises(PluginError, match="exploder.*fk_test_broken.*boom on import") as info:
        reg.build("exploder")
    assert isinstance(info.value.__cause__, RuntimeError) and str(info.value.__cause__) == "boom on import"
    with pytest.raises(PluginError) as info:
        reg.get("ghost")
    assert isinstance(info.value.__cause__, AttributeError)
    assert isinstance(flowkit.PluginError("x"), RuntimeError)
    # the scan happens once: no second round of warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert reg.names() == ["builtin_one", "fine"]


def test_plugin_that_fails_to_register_is_broken(plugin_path):
    make_dist(
        plugin_path,
        "fk-test-clash",
        "2.0",
        {"flowkit.samplers": {"euler": "fk_test_clash:Other", "notcallable": "fk_test_clash:VALUE"}},
        {"fk_test_clash": "class Other:\n    pass\nVALUE = 3\n"},
    )
    reg = Registry("flowkit.samplers", "sampler")

    class Builtin:
        pass

    reg.register("euler", Builtin)
    with pytest.warns(UserWarning) as record:
        assert reg.names() == ["euler"]
    messages = " | ".join(str(w.message) for w in record)
    assert "'euler' is already registered" in messages and "must be callable" in messages
    assert reg.get("euler") is Builtin  # a plug-in never replaces a built-in silently
    broken = {b.name: b for b in reg.broken()}
    assert set(broken) == {"euler", "notcallable"}
    assert isinstance(broken["euler"].error, ValueError) and isinstance(broken["notcallable"].error, TypeError)


def test_self_registering_plugin_module_is_not_a_conflict(plugin_path):
    source = """
        from flowkit.samplers.base import Sampler
        import fk_test_registry_holder as holder

        @holder.REG.register("selfreg")
        class SelfReg(Sampler):
            def _run(self, model, z1, generator, record):
                return z1, None, None
    """
    (plugin_path / "fk_test_registry_holder.py").write_text(
        "from flowkit.registry import Registry\nREG = Registry('flowkit.samplers', 'sampler')\n"
    )
    make_dist(
        plugin_path,
        "fk-test-selfreg",
        "1.0",
        {"flowkit.samplers": {"selfreg": "fk_test_selfreg:SelfReg"}},
        {"fk_test_selfreg": source},
    )
    import fk_test_registry_holder as holder

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert holder.REG.names() == ["selfreg"]
    assert holder.REG.entries()[0].source == "fk_test_selfreg 1.0"
    assert holder.REG.broken() == []


# -- the example plug-in's Heun sampler --------------------------------------------------
@pytest.fixture
def heun_cls(monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLE))
    from flowkit_plugin_example import HeunSampler

    yield HeunSampler
    sys.modules.pop("flowkit_plugin_example", None)


def test_heun_integrates_linear_ode_to_second_order(heun_cls):
    # dz/dt = -z integrated from t = 1 (z = 1) down to t = 0: exact z(0) = e.
    z1 = torch.ones(3, 2, dtype=torch.float64)
    errors = []
    for steps in (10, 20, 40):
        s = heun_cls(steps=steps)
        out = s.sample(lambda z, t, cond=None: -z, z1)
        assert s.nfe == 2 * steps
        errors.append(abs(out[0, 0].item() - math.e))
        # Heun's step factor for dz/dt = -z backwards in time is 1 + h + h^2/2 (h = 1/steps)
        assert out[0, 0].item() == pytest.approx((1 + 1 / steps + 0.5 / steps**2) ** steps, rel=1e-12)
    assert errors[0] < 2e-3 * math.e
    assert errors[0] / errors[1] == pytest.approx(4.0, rel=0.05)  # second order
    assert errors[1] / errors[2] == pytest.approx(4.0, rel=0.05)


def test_heun_exact_for_time_affine_drift_and_records_trajectory(heun_cls):
    # v(z, t) = 2t - 1: z(0) = z(1) - integral_0^1 (2t - 1) dt = z(1); z(0.5) = z(1) - 0.25... exact for trapezoid
    z1 = torch.randn(4, 3, dtype=torch.float64)
    res = heun_cls(steps=2).run(lambda z, t, cond=None: (2 * t - 1)[:, None] * torch.ones_like(z), z1, record=True)
    torch.testing.assert_close(res.samples, z1)
    torch.testing.assert_close(res.trajectory[1], z1 - 0.25)  # z(0.5) = z(1) - (t^2 - t)|_{0.5}^{1}
    assert res.times.tolist() == [1.0, 0.5, 0.0] and res.nfe == 4
    with pytest.raises(ValueError, match="steps"):
        heun_cls(steps=0)


# -- flowkit list --------------------------------------------------------------------------
def test_flowkit_list_shows_builtins_and_sources(capsys):
    assert main(["list"]) == 0
    text = capsys.readouterr().out
    for kind in ("couplers", "drifts", "samplers"):
        assert f"{kind}  (flowkit.{kind}" in text
    lines = [line.split() for line in text.splitlines()]
    for reg in (flowkit.couplers.COUPLERS, flowkit.drifts.DRIFTS, flowkit.samplers.SAMPLERS):
        for entry in reg.entries():
            assert [entry.name, *entry.source.split()] in lines, entry
    data = collect()
    drifts = next(r for r in data["registries"] if r["kind"] == "drift")
    assert {"name": "mlp", "source": BUILTIN} in drifts["entries"]
    assert main(["list", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == collect()


def test_format_listing_reports_broken_plugins():
    data = {
        "registries": [
            {
                "module": "flowkit.samplers",
                "group": "flowkit.samplers",
                "kind": "sampler",
                "entries": [
                    {"name": "euler", "source": BUILTIN},
                    {"name": "heun", "source": "flowkit-plugin-example 0.1.0"},
                ],
                "broken": [{"name": "exploder", "source": "bad 0.1", "error": "RuntimeError: boom"}],
            }
        ]
    }
    text = format_listing(data)
    assert "heun   flowkit-plugin-example 0.1.0" in text
    assert "sampler 'exploder' from bad 0.1: RuntimeError: boom" in text


def _python_with_path(path: Path, code: str, python: str = sys.executable) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(path), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    return subprocess.run([python, "-c", code], capture_output=True, text=True, env=env, timeout=120)


def test_global_registry_and_cli_with_broken_plugin_in_new_interpreter(tmp_path):
    """End to end on the real ``flowkit.samplers``: a broken plug-in does not break `flowkit list`."""
    make_dist(
        tmp_path,
        "fk-test-broken",
        "0.1",
        {"flowkit.samplers": {"exploder": "fk_test_broken:Thing"}},
        {"fk_test_broken": "raise RuntimeError('boom on import')\n"},
    )
    code = "import sys, flowkit.cli; sys.exit(flowkit.cli.main(['list', '--strict']))"
    proc = _python_with_path(tmp_path, code)
    assert proc.returncode == 1, proc.stderr  # --strict: broken plug-ins fail the command
    assert "sampler 'exploder' from fk_test_broken 0.1: RuntimeError: boom on import" in proc.stdout
    listed = {line.split()[0] for line in proc.stdout.splitlines() if line.startswith("  ")}
    assert {"mlp", "transformer"} | set(flowkit.samplers.names()) | set(flowkit.couplers.names()) <= listed


@pytest.mark.slow
def test_pip_install_example_plugin_and_build_by_name(tmp_path):
    """Really pip-install the example into a venv layered over the test environment."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = str(venv / ("Scripts" if os.name == "nt" else "bin") / "python")
    # layer it over THIS environment (which may itself be a venv, so --system-site-packages
    # would reach the wrong one): addsitedir also runs its .pth files (the editable flowkit)
    own_site = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    lines = "".join(f"import site; site.addsitedir({p!r})\n" for p in site.getsitepackages())
    Path(own_site, "zz_layer.pth").write_text(lines)
    # build from a copy: setuptools writes build/ and *.egg-info next to the sources
    source = shutil.copytree(EXAMPLE, tmp_path / "src", ignore=shutil.ignore_patterns("build", "*.egg-info"))
    # the venv sees this environment's pip, setuptools, torch and (editable) flowkit
    pip = subprocess.run(
        [python, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index", "--quiet", str(source)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert pip.returncode == 0, pip.stdout + pip.stderr
    code = textwrap.dedent(
        """
        import json, torch, flowkit, flowkit.cli
        s = flowkit.samplers.build("heun", steps=10)
        out = s.sample(lambda z, t, cond=None: -z, torch.ones(1, 1, dtype=torch.float64))
        entry = next(e for e in flowkit.samplers.SAMPLERS.entries() if e.name == "heun")
        print(json.dumps({"value": out.item(), "nfe": s.nfe, "source": entry.source, "cls": type(s).__module__}))
        flowkit.cli.main(["list"])
        """
    )
    proc = subprocess.run([python, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.splitlines()[0])
    assert result["source"] == "flowkit_plugin_example 0.1.0"
    assert result["cls"] == "flowkit_plugin_example" and result["nfe"] == 20
    assert result["value"] == pytest.approx(1.105**10, rel=1e-12)
    assert any(line.split() == ["heun", "flowkit_plugin_example", "0.1.0"] for line in proc.stdout.splitlines())
    # the sampler contract tests loop over the registered names: the installed plug-in gets them
    contract = subprocess.run(
        [
            python,
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            "-o",
            "addopts=",
            "-k",
            "heun",
            str(ROOT / "tests" / "core" / "samplers" / "test_sampler_contract.py"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert contract.returncode == 0 and " passed" in contract.stdout, contract.stdout + contract.stderr
    assert "6 passed" in contract.stdout  # shape/dtype x2, record, callback, cond, declaration
    # and the environment the tests run in is untouched
    assert "heun" not in Registry("flowkit.samplers", "sampler").names()
