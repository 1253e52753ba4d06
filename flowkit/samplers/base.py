"""The sampler contract shared by every sampler: the base class owns the loop, a sampler its step.

``sampler.sample(model, z1, cond=None, generator=None)`` integrates from the noise end
t = 1 down to the data end t = 0 and returns the samples; afterwards ``sampler.nfe``
holds the number of model evaluations. ``sampler.run(...)`` takes the same arguments
plus ``record`` and returns a :class:`flowkit.types.SampleResult` with the trajectory.
Both take ``callback`` (called after every step with ``{"i", "t", "t_next", "z",
"denoised"}``, k-diffusion's shape) and ``progress`` (a tqdm bar over the steps).

:class:`Sampler` owns the time grid, the loop, NFE counting, trajectory recording, the
callback and the progress bar. A new sampler writes its update rule,
:meth:`Sampler.step` (torchdiffeq's ``_step_func`` shape: one step from ``t`` to
``t_next``), and, where needed, :meth:`Sampler.grid` (a non-uniform grid) and
:meth:`Sampler.start` (the initial state, or work done once per run).

Example:
    >>> import torch
    >>> from flowkit.samplers.base import Sampler
    >>> class Midpoint(Sampler):
    ...     def __init__(self, steps: int = 4):
    ...         self.steps = steps
    ...     def step(self, ctx, z, t, t_next):
    ...         h = t - t_next
    ...         return z - h * ctx.model(z - h / 2 * ctx.model(z, t), t - h / 2)
    >>> seen = []
    >>> record = lambda state: seen.append(state["t_next"])
    >>> out = Midpoint().sample(lambda z, t, cond=None: -z, torch.ones(1, 1), callback=record)
    >>> round(out.item(), 4), seen                     # (1 + h + h^2/2)^4 with h = 1/4
    (2.6949, [0.75, 0.5, 0.25, 0.0])
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Iterator, Optional, Union

import torch
from tqdm.auto import tqdm

from flowkit.checks import check_positive_int, check_same_batch, check_tensor
from flowkit.rng import draw
from flowkit.types import DriftModel, SampleResult

Callback = Callable[[dict[str, Any]], None]
StepOutput = Union[torch.Tensor, tuple[torch.Tensor, Optional[torch.Tensor]]]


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


@dataclass
class StepContext:
    """What a step can use besides its state and times.

    Attributes:
        model: the model as ``model(z, t)`` (``t`` a float or a (B,) tensor), counted.
        generator: the random source of the run (None: torch's global one).
        grid: the run's times, 1 first.
        i: index of the current step (``grid[i] -> grid[i + 1]``).
        want_denoised: a callback is listening, so a step should return its estimate of
            z at t = 0 when it has one (it may skip that work otherwise).
        state: per-run scratch space, filled by :meth:`Sampler.start`.
    """

    model: CountingModel
    generator: Optional[torch.Generator]
    grid: list[float] = field(default_factory=list)
    i: int = 0
    want_denoised: bool = False
    state: dict[str, Any] = field(default_factory=dict)

    @property
    def last(self) -> bool:
        """True on the final step of the grid."""
        return self.i == len(self.grid) - 2


# What ``integrate`` returns: (samples, recorded states or None, their times or None).
RunOutput = tuple[torch.Tensor, Optional[list[torch.Tensor]], Optional[list[float]]]


def time_grid(steps: int, t_end: float = 0.0, shift: float = 1.0) -> list[float]:
    """``steps + 1`` times from 1 down to ``t_end`` (exact end points), optionally shifted.

    ``shift`` maps each equally spaced time ``t`` to ``shift * t / (1 + (shift - 1) * t)``
    (the time shift of Esser et al. 2024, diffusers' ``FlowMatchEulerDiscreteScheduler``):
    ``shift > 1`` spends more of the steps near the noise end, ``shift < 1`` near the
    data end, 1 is the uniform grid. Few-step sampling of a guided flow gains from
    ``shift`` 2-4 (docs/quality.md).

    Args:
        steps: number of intervals (>= 1).
        t_end: the last time (0 for flows; a small positive time for score SDEs).
        shift: positive time-shift factor.

    Returns:
        The times, 1 first and ``t_end`` last.

    Example:
        >>> time_grid(4)
        [1.0, 0.75, 0.5, 0.25, 0.0]
        >>> [round(t, 3) for t in time_grid(4, shift=3.0)]
        [1.0, 0.9, 0.75, 0.5, 0.0]
    """
    check_positive_int(steps, "steps")
    shift = check_shift(shift)
    if shift == 1.0:
        grid = [1.0 - (1.0 - t_end) * k / steps for k in range(steps + 1)]
    else:
        grid = [
            t_end + (1.0 - t_end) * shift * u / (1.0 + (shift - 1.0) * u)
            for u in (1.0 - k / steps for k in range(steps + 1))
        ]
    grid[0], grid[-1] = 1.0, t_end  # no round-off at either end
    return grid


def check_shift(shift: Any, name: str = "shift") -> float:
    """A finite, positive time-shift factor as a float (ValueError naming ``name`` otherwise)."""
    if isinstance(shift, bool) or not isinstance(shift, (int, float)) or not math.isfinite(shift) or shift <= 0:
        raise ValueError(f"{name} must be a finite number > 0 (1 = equal steps), got {shift!r}")
    return float(shift)


@contextlib.contextmanager
def _progress_bar(enabled: bool, total: Optional[int]) -> Iterator[Any]:
    if not enabled:
        yield None
        return
    bar = tqdm(total=total, unit="step", dynamic_ncols=True, leave=False)
    try:
        yield bar
    finally:
        bar.close()


class Sampler:
    """Base class of all samplers.

    A subclass writes :meth:`step`; the default :meth:`grid` is ``self.steps`` steps
    from 1 to 0, equal or shifted by ``self.shift`` where the sampler has one
    (:func:`time_grid`).

    Class attributes (read by :mod:`flowkit.fit`):
        needs: "drift" (the model outputs a velocity) or "score" (grad log p_t).
        sde_type: for a score sampler, the :class:`flowkit.sde.SDE` class it integrates;
            it then takes that SDE object as its ``sde`` option.
    """

    nfe: int = 0
    needs: ClassVar[str] = "drift"
    sde_type: ClassVar[Optional[type]] = None

    # -- what a sampler writes ----------------------------------------------------------
    def grid(self) -> list[float]:
        """The times of the run, from 1 down (default: ``time_grid(self.steps, shift=self.shift)``)."""
        return time_grid(self.steps, shift=getattr(self, "shift", 1.0))  # type: ignore[attr-defined]

    def start(self, ctx: StepContext, z1: torch.Tensor) -> torch.Tensor:
        """The state at ``grid[0]`` for noise ``z1`` (default: ``z1``); may fill ``ctx.state``."""
        return z1

    def step(self, ctx: StepContext, z: torch.Tensor, t: float, t_next: float) -> StepOutput:
        """One update from time ``t`` to ``t_next`` < ``t``.

        Returns:
            The new state, or ``(new state, denoised)`` with ``denoised`` the current
            estimate of z at t = 0 (None when the sampler has none).
        """
        raise NotImplementedError(f"{type(self).__name__} must define step(ctx, z, t, t_next)")

    # -- the loop -------------------------------------------------------------------------
    def integrate(
        self,
        ctx: StepContext,
        z1: torch.Tensor,
        record: bool,
        callback: Optional[Callback] = None,
        bar: Any = None,
    ) -> RunOutput:
        """Run the grid: ``start``, then ``step`` per interval, recording and reporting."""
        ctx.grid = grid = list(self.grid())
        z = self.start(ctx, z1)
        states = [z] if record else None
        for i, (t, t_next) in enumerate(zip(grid[:-1], grid[1:])):
            ctx.i = i
            out = self.step(ctx, z, t, t_next)
            z, denoised = out if isinstance(out, tuple) else (out, None)
            if states is not None:
                states.append(z)
            if callback is not None:
                callback({"i": i, "t": t, "t_next": t_next, "z": z, "denoised": denoised})
            if bar is not None:
                bar.update(1)
        return z, states, (grid if record else None)

    def _steps_hint(self) -> Optional[int]:
        steps = getattr(self, "steps", None)
        return steps if isinstance(steps, int) else None

    def run(
        self,
        model: DriftModel,
        z1: torch.Tensor,
        cond: Optional[torch.Tensor] = None,
        generator: Optional[torch.Generator] = None,
        record: bool = False,
        *,
        callback: Optional[Callback] = None,
        progress: bool = False,
    ) -> SampleResult:
        """Sample and return a :class:`SampleResult` (samples, nfe, optional trajectory).

        Args:
            model, z1, cond, generator: as for :meth:`sample`.
            record: keep the trajectory (the start state, then the state after every step).
            callback: called after every step with ``{"i", "t", "t_next", "z", "denoised"}``.
            progress: show a tqdm bar over the steps.
        """
        check_tensor(z1, "z1")
        if cond is not None:
            check_same_batch(z1, cond, "z1", "cond")
        if callback is not None and not callable(callback):
            raise TypeError(f"callback must be callable, got {type(callback).__name__}")
        counted = CountingModel(model, cond)
        with torch.no_grad(), _progress_bar(progress, self._steps_hint()) as bar:
            ctx = StepContext(counted, generator, want_denoised=callback is not None)
            samples, states, times = self.integrate(ctx, z1, record, callback, bar)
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
        *,
        callback: Optional[Callback] = None,
        progress: bool = False,
    ) -> torch.Tensor:
        """Map noise ``z1`` (t = 1) to samples (t = 0); sets ``self.nfe``.

        Args:
            model: ``model(z, t, cond)`` with ``t`` of shape (B,).
            z1: noise batch (B, ...).
            cond: optional per-row conditioning (B,) passed through to the model.
            generator: random source for stochastic samplers.
            callback: called after every step with ``{"i", "t", "t_next", "z", "denoised"}``.
            progress: show a tqdm bar over the steps.

        Returns:
            Tensor of the same shape as ``z1``.
        """
        return self.run(model, z1, cond, generator, callback=callback, progress=progress).samples

    def __repr__(self) -> str:
        opts = ", ".join(f"{k}={v!r}" for k, v in vars(self).items() if not k.startswith("_") and k != "nfe")
        return f"{type(self).__name__}({opts})"


def randn_like(x: torch.Tensor, generator: Optional[torch.Generator]) -> torch.Tensor:
    """Gaussian noise like ``x`` drawn from ``generator`` (which may live on CPU).

    With a :class:`flowkit.rng.RankGenerator` these are this rank's rows of the
    one-process draw (:func:`flowkit.rng.draw`).
    """
    if generator is None or generator.device == x.device:
        return draw(torch.randn, x.shape, generator, dtype=x.dtype, device=x.device)
    return draw(torch.randn, x.shape, generator, dtype=x.dtype).to(x.device)
