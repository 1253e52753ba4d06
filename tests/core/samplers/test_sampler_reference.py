"""Every built-in sampler reproduces, bitwise on CPU, outputs recorded before its loop moved
into the base class (``data/sampler_reference.json``, floats stored as ``float.hex``).

Regenerate the file (``python tests/core/samplers/test_sampler_reference.py``) only for a change of
results that is intended, and say so in the commit.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch

import flowkit

REFERENCE = Path(__file__).with_name("data") / "sampler_reference.json"

CASES = {
    "euler-1": ("euler", {"steps": 1}),
    "euler-5": ("euler", {"steps": 5}),
    "adaptive-dopri5": ("adaptive", {"rtol": 1e-4, "atol": 1e-4, "record_steps": 4}),
    "adaptive-rk4": ("adaptive", {"method": "rk4", "step_size": 0.25, "record_steps": 2}),
    "divsde-1": ("divsde", {"steps": 1, "eta": 0.3}),
    "divsde-5-eta0": ("divsde", {"steps": 5, "eta": 0.0}),
    "divsde-5": ("divsde", {"steps": 5, "eta": 0.3}),
    "drift_sde-5-eta0": ("drift_sde", {"steps": 5, "eta": 0.0}),
    "drift_sde-5": ("drift_sde", {"steps": 5, "eta": 0.7}),
    "vp_sde-5": ("vp_sde", {"steps": 5}),
    "vp_sde-5-flow": ("vp_sde", {"steps": 5, "probability_flow": True}),
    "vp_sde-5-noise-last": ("vp_sde", {"steps": 5, "noise_last": True, "beta_max": 10.0}),
    "ve_sde-4": ("ve_sde", {"steps": 4, "sigma_max": 5.0}),
    "ve_sde-4-flow": ("ve_sde", {"steps": 4, "sigma_max": 5.0, "probability_flow": True, "eps": 0.01}),
}
DTYPES = {"float32": torch.float32, "float64": torch.float64}


def model(z: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
    """A nonlinear field of z, t and cond (so a wrong time, state or cond shows)."""
    return 0.5 * torch.tanh(z) - t[:, None] * z + 0.1 * cond[:, None] * t[:, None] ** 2


def outputs(case: str, dtype: torch.dtype) -> dict[str, list[str]]:
    name, options = CASES[case]
    sampler = flowkit.samplers.build(name, **options)
    z1 = torch.randn(3, 2, generator=torch.Generator().manual_seed(7), dtype=dtype)
    cond = torch.tensor([0.0, 1.0, -2.0], dtype=dtype)
    plain = sampler.sample(model, z1, cond, generator=torch.Generator().manual_seed(11))
    nfe = sampler.nfe
    rec = sampler.run(model, z1, cond, generator=torch.Generator().manual_seed(11), record=True)
    hexes = lambda x: [float(v).hex() for v in x.flatten().tolist()]  # noqa: E731
    return {
        "samples": hexes(plain),
        "nfe": [str(nfe), str(rec.nfe)],
        "recorded": hexes(rec.samples),
        "trajectory": hexes(rec.trajectory),
        "trajectory_shape": [str(s) for s in rec.trajectory.shape],
        "times": hexes(rec.times),
    }


def all_outputs() -> dict[str, dict[str, list[str]]]:
    return {f"{case}/{d}": outputs(case, dt) for case in CASES for d, dt in DTYPES.items()}


@pytest.mark.parametrize("key", [f"{c}/{d}" for c in CASES for d in DTYPES])
def test_sampler_reproduces_reference_bitwise(key):
    torch.set_num_threads(1)
    case, dtype = key.split("/")
    expected = json.loads(REFERENCE.read_text())[key]
    assert outputs(case, DTYPES[dtype]) == expected


if __name__ == "__main__":
    torch.set_num_threads(1)
    rows = sorted(all_outputs().items())
    REFERENCE.write_text("{\n" + ",\n".join(f"{json.dumps(k)}: {json.dumps(v)}" for k, v in rows) + "\n}\n")
    print(f"wrote {REFERENCE}", file=sys.stderr)
