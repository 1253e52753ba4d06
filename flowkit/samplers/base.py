"""The sampler contract shared by every sampler (k-diffusion style: one signature for all).

``sampler.sample(model, z1, cond=None, generator=None)`` integrates from the noise end
t = 1 down to the data end t = 0 and returns the samples; afterwards ``sampler.nfe``
holds the number of model evaluations. ``sampler.run(...)`` takes the same arguments
plus ``record`` and returns a :class:`flowkit.types.SampleResult` with the trajectory.

A new sampler subclasses :class:`Sampler` and writes one method, :meth:`Sampler._run`;
the base class checks the inputs and counts model evaluations.
"""
from __future__ import annotations

import abc
from typing import Callable, ClassVar, Optional

import torch

from flowkit.checks import check_same_batch, check_tensor
from flowkit.types import DriftModel, SampleResult


class CountingModel:
    """Wraps ``model(z, t, cond)``: counts calls and turns a float time into a (B,) tensor."""

    def __init__(self, model: DriftModel, cond: Optional[torch.Tensor]) -> None:
        self.model = model
        self.cond = cond
        self.calls = 0

    def __call__(self, z: torch.Tensor, t: float | torch.Tensor) -> torch.Tensor:
        if not isinstance(t, torch.Tensor) or t.dim() == 0:
            t = torch.full((z.shape[0],), float(t), dtype=z.dtype, device=z.device)
        self.calls += 1
        out = self.model(z, t, self.cond)
        if out.shape != z.shape:
            raise ValueError(f"model returned shape {tuple(out.shape)} for input of shape {tuple(z.shape)}")
        return out


# What ``_run`` returns: (samples, recorded states or None, their times or None).
RunOutput = tuple[torch.Tensor, Optional[list[torch.Tensor]], Optional[list[float]]]


class Sampler(abc.ABC):
    """Base class of all samplers.

    Class attributes (read by :mod:`flowkit.fit`):
        needs: "drift" (the model outputs a velocity) or "score" (grad log p_t).
        sde_type: for a score sampler, the :class:`flowkit.sde.SDE` class it integrates;
            it then takes that SDE object as its ``sde`` option.
    """

    nfe: int = 0
    needs: ClassVar[str] = "drift"
    sde_type: ClassVar[Optional[type]] = None

    @abc.abstractmethod
    def _run(self, model: CountingModel, z1: torch.Tensor, generator: Optional[torch.Generator], record: bool) -> RunOutput:
        """Integrate from ``z1`` at t = 1 to t = 0.

        Returns ``(samples, states, times)``; ``states``/``times`` list the recorded
        trajectory (input noise first) when ``record`` is true, else None.
        """

    def run(
        self,
        model: DriftModel,
        z1: torch.Tensor,
        cond: Optional[torch.Tensor] = None,
        generator: Optional[torch.Generator] = None,
        record: bool = False,
    ) -> SampleResult:
        """Sample and return a :class:`SampleResult` (samples, nfe, optional trajectory)."""
        check_tensor(z1, "z1")
        if cond is not None:
            check_same_batch(z1, cond, "z1", "cond")
        counted = CountingModel(model, cond)
        with torch.no_grad():
            samples, states, times = self._run(counted, z1, generator, record)
        self.nfe = counted.calls
        traj = torch.stack(states) if record and states else None
        tt = torch.tensor(times, dtype=z1.dtype) if record and times else None
        return SampleResult(samples=samples, nfe=counted.calls, trajectory=traj, times=tt)

    def sample(
        self,
        model: DriftModel,
        z1: torch.Tensor,
        cond: Optional[torch.Tensor] = None,
        generator: Optional[torch.Generator] = None,
    ) -> torch.Tensor:
        """Map noise ``z1`` (t = 1) to samples (t = 0); sets ``self.nfe``.

        Args:
            model: ``model(z, t, cond)`` with ``t`` of shape (B,).
            z1: noise batch (B, ...).
            cond: optional per-row conditioning (B,) passed through to the model.
            generator: random source for stochastic samplers.

        Returns:
            Tensor of the same shape as ``z1``.
        """
        return self.run(model, z1, cond, generator).samples

    def __repr__(self) -> str:
        opts = ", ".join(f"{k}={v!r}" for k, v in vars(self).items() if not k.startswith("_") and k != "nfe")
        return f"{type(self).__name__}({opts})"


def randn_like(x: torch.Tensor, generator: Optional[torch.Generator]) -> torch.Tensor:
    """Gaussian noise like ``x`` drawn from ``generator`` (which may live on CPU)."""
    if generator is None or generator.device == x.device:
        return torch.randn(x.shape, dtype=x.dtype, device=x.device, generator=generator)
    return torch.randn(x.shape, dtype=x.dtype, generator=generator).to(x.device)


ScoreFn = Callable[[torch.Tensor, float], torch.Tensor]
