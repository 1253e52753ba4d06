"""Adaptive (or any torchdiffeq) ODE integration of dz/dt = v(z, t) from t = 1 to t = 0.

Wraps ``torchdiffeq.odeint``; the NFE reported is the number of model calls the solver
made (including its initial step-size probes).

Staying inside the trained time range: torchdiffeq's adaptive Runge-Kutta solvers step
PAST the last output time and interpolate back (dopri5 evaluated the model at t = -0.13
on a 2-D toy). For those methods the sampler passes ``step_t=[0]`` (unless the caller set
``step_t`` or ``jump_t``), which makes the solver land exactly on t = 0, and it clamps the
time handed to the model into [0, 1] as a guard against round-off (and against methods
such as the Adams family that have no ``step_t``).

The solver owns its loop, so ``callback`` is called at every MODEL EVALUATION (not at
output times): ``i`` counts evaluations, ``t`` is the time evaluated, ``t_next`` is None
(the solver chooses it, and may reject the step), ``z`` the state evaluated and
``denoised`` the straight-path estimate ``z - t v``. The progress bar counts evaluations.

Example:
    >>> import torch, flowkit
    >>> sampler = flowkit.samplers.build("adaptive", rtol=1e-6, atol=1e-6)
    >>> v = lambda z, t, cond=None: z                  # dz/dt = z  ->  z(0) = z(1) / e
    >>> out = sampler.sample(v, torch.ones(1, 1))
    >>> round(float(out), 4), sampler.nfe > 0
    (0.3679, True)
"""

from __future__ import annotations

from typing import Any, Optional

import torch
from torchdiffeq import odeint
from torchdiffeq._impl.odeint import SOLVERS  # the solver table odeint itself consults

from flowkit.checks import check_positive, check_positive_int
from flowkit.samplers._registry import register
from flowkit.samplers.base import Callback, RunOutput, Sampler, StepContext

# torchdiffeq methods built on RKAdaptiveStepsizeODESolver (they accept step_t / jump_t)
_RK_ADAPTIVE = {"dopri5", "dopri8", "bosh3", "fehlberg2", "adaptive_heun"}


def _solvers() -> list[str]:
    return sorted(SOLVERS)


@register("adaptive")
class AdaptiveSampler(Sampler):
    """torchdiffeq ODE sampler.

    Args:
        method: any torchdiffeq method ("dopri5", "dopri8", "bosh3", "rk4", "euler", ...).
        rtol: relative tolerance.
        atol: absolute tolerance.
        step_size: step size for fixed-grid methods (passed as ``options["step_size"]``).
        record_steps: with ``record=True``, the solution is returned at
            ``record_steps + 1`` equally spaced times from 1 to 0.
        options: further torchdiffeq ``options`` (e.g. ``{"max_num_steps": 10000}``).
    """

    def __init__(
        self,
        method: str = "dopri5",
        rtol: float = 1e-5,
        atol: float = 1e-5,
        step_size: Optional[float] = None,
        record_steps: int = 10,
        options: Optional[dict] = None,
    ) -> None:
        solvers = _solvers()
        if method not in solvers:
            raise ValueError(f"method must be one of {', '.join(solvers)}; got {method!r}")
        self.method = method
        self.rtol = check_positive(rtol, "rtol")
        self.atol = check_positive(atol, "atol")
        self.step_size = None if step_size is None else check_positive(step_size, "step_size")
        self.record_steps = check_positive_int(record_steps, "record_steps")
        if options is not None and not isinstance(options, dict):
            raise ValueError(f"options must be a dict of torchdiffeq options, got {type(options).__name__}")
        self.options = dict(options or {})
        if self.step_size is not None:
            self.options["step_size"] = self.step_size

    def _steps_hint(self) -> Optional[int]:
        return None  # the solver picks its steps: the bar counts model evaluations

    def integrate(
        self,
        ctx: StepContext,
        z1: torch.Tensor,
        record: bool,
        callback: Optional[Callback] = None,
        bar: Any = None,
    ) -> RunOutput:
        # torchdiffeq owns the loop: callback and bar follow the model evaluations
        n = self.record_steps if record else 1
        times = torch.linspace(1.0, 0.0, n + 1, dtype=z1.dtype, device=z1.device)

        options = dict(self.options)
        if self.method in _RK_ADAPTIVE and "step_t" not in options and "jump_t" not in options:
            options["step_t"] = torch.zeros(1, dtype=z1.dtype, device=z1.device)

        def func(t: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
            t = t.clamp(0.0, 1.0)
            v = ctx.model(z, t)
            if callback is not None:
                tf = float(t)
                callback({"i": ctx.i, "t": tf, "t_next": None, "z": z, "denoised": z - tf * v})
            if bar is not None:
                bar.update(1)
            ctx.i += 1
            return v

        sol = odeint(func, z1, times, rtol=self.rtol, atol=self.atol, method=self.method, options=options or None)
        if not record:
            return sol[-1], None, None
        return sol[-1], list(sol.unbind(0)), times.tolist()
