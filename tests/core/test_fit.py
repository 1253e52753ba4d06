"""flowkit.fit: objective/sampler fit from declarations; score samplers get the objective's SDE."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import flowkit
from flowkit.fit import build_sampler, check_fit, fitting_samplers, prediction, requirement
from flowkit.registry import Entry
from flowkit.samplers import SAMPLERS, Sampler
from flowkit.samplers.reverse_sde import ReverseSDESampler
from flowkit.sde import VESDE, VPSDE

ROOT = Path(__file__).resolve().parents[2]
DRIFT_BUILTINS = ["adaptive", "divsde", "dpmpp_2m", "drift_sde", "euler"]


def test_builtin_declarations():
    assert fitting_samplers("derode") == DRIFT_BUILTINS
    assert fitting_samplers("dsm_vp") == ["vp_sde"] and fitting_samplers("dsm_ve") == ["ve_sde"]
    assert prediction("derode") == ("drift", None) and requirement("vp_sde") == ("score", VPSDE)
    assert requirement(flowkit.samplers.build("ve_sde", steps=2)) == ("score", VESDE)


class Undeclared(Sampler):  # a plug-in from before the declarations: a drift sampler
    steps = 1

    def step(self, ctx, z, t, t_next):
        return z - (t - t_next) * ctx.model(z, t)


class PluginVP(ReverseSDESampler):  # a plug-in score sampler: fits through its declaration only
    sde_type = VPSDE

    def __init__(self, sde: VPSDE, steps: int = 10) -> None:
        super().__init__(sde, steps)


@pytest.fixture
def plugins(monkeypatch):
    monkeypatch.setitem(SAMPLERS._entries, "zz_undeclared", Entry("zz_undeclared", Undeclared, "fk-test 0"))
    monkeypatch.setitem(SAMPLERS._entries, "zz_vp", Entry("zz_vp", PluginVP, "fk-test 0"))


def test_registered_plugins_are_computed_not_tabled(plugins):
    assert fitting_samplers("derode") == DRIFT_BUILTINS + ["zz_undeclared"]
    assert fitting_samplers("dsm_vp") == ["vp_sde", "zz_vp"] and fitting_samplers("dsm_ve") == ["ve_sde"]
    dsm = flowkit.objectives.build("dsm_vp", beta_max=10.0)
    sampler = build_sampler("zz_vp", dsm, steps=3)
    assert sampler.sde is dsm.sde
    check_fit("derode", Undeclared())


def test_score_sampler_receives_the_objectives_sde_and_samples_like_it():
    dsm = flowkit.objectives.build("dsm_ve", sigma_min=0.05, sigma_max=7.0)
    sampler = build_sampler("ve_sde", dsm, steps=20)
    assert sampler.sde is dsm.sde
    # independent reference: the generic reverse-SDE sampler on an SDE built from the numbers
    ref = ReverseSDESampler(VESDE(sigma_min=0.05, sigma_max=7.0), steps=20)
    score = lambda z, t, cond=None: -z / (1 + t[:, None])  # noqa: E731
    z1 = torch.randn(5, 3, generator=torch.Generator().manual_seed(1))
    a = sampler.sample(score, z1, generator=torch.Generator().manual_seed(2))
    b = ref.sample(score, z1, generator=torch.Generator().manual_seed(2))
    assert torch.equal(a, b)
    with pytest.raises(ValueError, match="sigma_max=3.0 contradicts the given sde's sigma_max=7.0"):
        build_sampler("ve_sde", dsm, sigma_max=3.0)
    with pytest.raises(ValueError, match="sde option differs"):
        build_sampler("ve_sde", dsm, sde=VESDE(sigma_max=7.0))
    with pytest.raises(TypeError, match="sde must be a flowkit.sde.VESDE, got VPSDE"):
        flowkit.samplers.build("ve_sde", sde=VPSDE())


def test_misfit_is_one_line_with_advice():
    with pytest.raises(ValueError) as info:
        build_sampler("vp_sde", "derode")
    msg = str(info.value)
    assert "\n" not in msg
    assert msg == (
        "sampler 'vp_sde' integrates a score under VPSDE, but objective 'derode' predicts a drift; "
        "samplers that fit: " + ", ".join(DRIFT_BUILTINS)
    )
    with pytest.raises(
        ValueError,
        match="integrates a score under VESDE, but objective 'dsm_vp' predicts a score under VPSDE; "
        "samplers that fit: vp_sde",
    ):
        check_fit("dsm_vp", "ve_sde")


def test_undeclared_objective_is_a_drift_objective_and_bad_declarations_are_named():
    class Loss:
        def __call__(self, model, batch, generator=None): ...

    assert prediction(Loss()) == ("drift", None)

    class Weird:
        predicts = "energy"

    with pytest.raises(ValueError, match="declares predicts='energy'"):
        fitting_samplers(Weird())


def test_readme_compose_block_runs_in_a_fresh_interpreter(tmp_path):
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Compose in Python") :]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    assert "flowkit.objectives.build" in code
    proc = subprocess.run(
        [sys.executable, "-c", "import torch; torch.set_num_threads(1)\n" + code],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
