"""Conditioning by inpainting: any sampler fills in what is not given.

A :class:`Known` holds values and a mask: True where a value is given. It lives in the
sample's own space (the entries of ``z``, e.g. latent tokens) or, with ``space``, in the
space of a differentiable map of the sample (e.g. a decoder's joint positions).
:class:`InpaintingSampler` wraps any sampler, registered or not, and keeps its contract
(``sample`` / ``run``, ``callback``, ``progress``, ``nfe``); the given part is carried
along the probability path through the given values, the sampler integrates the rest.

Two modes (docs/math.md measures them on closed-form conditionals; "guide" at scale 4
is the default, replacement alone is biased towards the unconditional distribution):

- ``"replace"`` (RePaint / MDM's inpainting, for flows): the given entries of the state
  are set to their point on the path, ``z_t = (1 - t) x + t z1`` (for a score sampler
  ``alpha(t) x + std(t) z1`` of its SDE), with ``z1`` the run's own noise, after every
  step and wherever the model is evaluated; the model's output on them is the path's
  (velocity ``z1 - x``), so the output holds ``x`` exactly. Costs nothing extra.
- ``"guide"``: replacement plus reconstruction guidance (Ho et al. 2022, "Video
  Diffusion Models", eq. 7): the data estimate ``x0_hat`` (``z - t v`` for a velocity,
  Tweedie's formula for a score) is moved by ``-scale * alpha(t) * grad_z L`` with
  ``L = 1/2 |mask * (space(x0_hat) - values)|^2``, so the free entries move towards
  what agrees with the given ones instead of only seeing them. The gradient runs through
  the model (and ``space``): about 3x the time of an evaluation. A ``Known`` in another
  space (``space`` given) can only be guided.

``divsde`` evaluates its model only at t = 1, where the path holds nothing of the given
values: inpainted, its free entries are its unconditional ones.

Example:
    >>> import torch, flowkit
    >>> from flowkit.samplers import InpaintingSampler, Known
    >>> v = lambda z, t, cond=None: (z - torch.tensor([1.0, 2.0])) / t[:, None]  # straight to (1, 2)
    >>> known = Known(values=torch.tensor([[5.0, 0.0]]), mask=torch.tensor([[True, False]]))
    >>> sampler = InpaintingSampler("euler", known, steps=4)
    >>> sampler.sample(v, torch.zeros(1, 2)).tolist()                # x fixed at 5, y filled in
    [[5.0, 2.0]]
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Literal, Optional, Union

import torch

from flowkit.checks import check_nonnegative, check_tensor
from flowkit.samplers._registry import SAMPLERS
from flowkit.samplers.base import Callback, RunOutput, Sampler, StepContext, StepOutput
from flowkit.sde.base import expand_as_batch
from flowkit.types import DriftModel, SampleResult

Mode = Literal["replace", "guide"]
_MIN_T = 1e-6  # below this a velocity's data estimate is the state itself: nothing to guide


@dataclass(frozen=True)
class Known:
    """What an inpainting run holds: values and where they are given.

    Attributes:
        values: (B, ...) given values, shaped like the sample (or like ``space(sample)``);
            entries where ``mask`` is False are ignored (they may be NaN).
        mask: bool tensor broadcastable to ``values``; True where a value is given.
        space: None (``values`` are entries of the sample itself) or a differentiable
            map from a sample (B, ...) to the space of ``values`` (e.g. a decoder).
    """

    values: torch.Tensor
    mask: torch.Tensor
    space: Optional[Callable[[torch.Tensor], torch.Tensor]] = None

    def checked(self) -> "Known":
        """A copy with a bool mask of ``values``' shape and zeros where nothing is given.

        Raises:
            ValueError: a mask that does not broadcast to ``values``, no given entry, or a
                non-finite given value (each named).
        """
        values = check_tensor(self.values, "known.values", finite=False)
        mask = torch.as_tensor(self.mask, device=values.device)
        if mask.dtype != torch.bool:
            raise ValueError(f"known.mask must be a bool tensor, got {mask.dtype}")
        try:
            mask = torch.broadcast_to(mask, values.shape)
        except RuntimeError:
            raise ValueError(
                f"known.mask of shape {tuple(mask.shape)} does not broadcast to known.values {tuple(values.shape)}"
            ) from None
        if not bool(mask.any()):
            raise ValueError("known.mask gives no value (all False): nothing to inpaint from")
        if not bool(torch.isfinite(values[mask]).all()):
            raise ValueError("known.values must be finite where known.mask is True")
        return Known(torch.where(mask, values, torch.zeros_like(values)), mask, self.space)


class _Path:
    """The probability path through the given values for one run's noise ``z1``.

    Flow samplers (``needs = "drift"``): ``z_t = (1 - t) x + t z1``, data estimate
    ``z - t v``. Score samplers: ``alpha(t) x + std(t) z1`` of the sampler's SDE, data
    estimate Tweedie's ``(z + std^2 s) / alpha``.
    """

    def __init__(self, sampler: Sampler, known: Known, z1: torch.Tensor) -> None:
        self.sde = getattr(sampler, "sde", None) if sampler.needs == "score" else None
        self.known = known
        self.z1 = z1

    def _times(self, t: Any, like: torch.Tensor) -> torch.Tensor:
        if not isinstance(t, torch.Tensor) or t.dim() == 0:
            t = torch.full((like.shape[0],), float(t), dtype=like.dtype, device=like.device)
        return t

    def coefficients(self, t: Any, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(alpha(t), std(t)) as (B, 1, ..., 1) tensors: z_t = alpha x + std z1."""
        t = self._times(t, like)
        if self.sde is None:
            alpha, std = 1.0 - t, t
        else:
            alpha, std = self.sde.marginal_prob(torch.ones_like(like), t)
            alpha = alpha.reshape(like.shape[0], -1)[:, 0]
        return expand_as_batch(alpha, like, "alpha"), expand_as_batch(std, like, "std")

    def point(self, t: Any, like: torch.Tensor) -> torch.Tensor:
        """The path at time ``t`` (the given values at t = 0)."""
        alpha, std = self.coefficients(t, like)
        return alpha * self.known.values + std * self.z1

    def output(self, z: torch.Tensor, t: Any) -> torch.Tensor:
        """The model output of the path itself: velocity ``z1 - x``, or score ``-z1 / std``."""
        if self.sde is None:
            return self.z1 - self.known.values
        _, std = self.coefficients(t, z)
        return -self.z1 / std

    def denoised(self, z: torch.Tensor, out: torch.Tensor, t: Any) -> torch.Tensor:
        alpha, std = self.coefficients(t, z)
        if self.sde is None:
            return z - std * out
        return (z + std**2 * out) / alpha

    def output_from(self, z: torch.Tensor, x0: torch.Tensor, t: Any) -> torch.Tensor:
        """Inverse of :meth:`denoised`: the output whose data estimate is ``x0``."""
        alpha, std = self.coefficients(t, z)
        if self.sde is None:
            return (z - x0) / std
        return (alpha * x0 - z) / std**2


class _ConstrainedModel:
    """``model(z, t, cond)`` that sees the given entries on the path (and is guided towards them)."""

    def __init__(self, model: DriftModel, path: _Path, mode: str, scale: float) -> None:
        self.model, self.path, self.mode, self.scale = model, path, mode, scale
        self.in_sample_space = path.known.space is None

    def __call__(self, z: torch.Tensor, t: torch.Tensor, cond: Optional[torch.Tensor] = None) -> torch.Tensor:
        known = self.path.known
        if self.in_sample_space:
            z = torch.where(known.mask, self.path.point(t, z), z)
        guide = self.mode == "guide" and self.scale > 0 and float(t.min()) > _MIN_T
        if not guide:
            out = self.model(z, t, cond)
        else:
            out = self._guided(z, t, cond)
        if self.in_sample_space:
            out = torch.where(known.mask, self.path.output(z, t), out)
        return out

    def _guided(self, z: torch.Tensor, t: torch.Tensor, cond: Optional[torch.Tensor]) -> torch.Tensor:
        known = self.path.known
        with torch.enable_grad():
            zz = z.detach().requires_grad_(True)
            out = self.model(zz, t, cond)
            x0 = self.path.denoised(zz, out, t)
            y = x0 if known.space is None else known.space(x0)
            if y.shape != known.values.shape:
                raise ValueError(
                    f"known.values have shape {tuple(known.values.shape)} but the sample maps to {tuple(y.shape)}"
                )
            loss = 0.5 * (known.mask * (y - known.values)).pow(2).sum()
            (grad,) = torch.autograd.grad(loss, zz)
        out, x0 = out.detach(), x0.detach()
        alpha, _ = self.path.coefficients(t, z)
        return self.path.output_from(z, x0 - self.scale * alpha * grad, t)


class InpaintingSampler(Sampler):
    """Any sampler, with part of the sample given (see the module docstring).

    Args:
        base: a sampler, or a registered sampler name (built with ``base_options``).
        known: the given values and their mask (:class:`Known`), batch-first like ``z1``.
        mode: "replace" or "guide" (reconstruction guidance on top of replacement).
        scale: guidance strength of "guide" (Ho et al.'s w_r; 0 = "replace").
        **base_options: options of ``base`` when it is given by name.

    The sampler's class attributes (``needs``, ``sde_type``) are the base's, so
    :mod:`flowkit.fit` judges it as its base.
    """

    def __init__(
        self,
        base: Union[Sampler, str],
        known: Known,
        mode: Mode = "guide",
        scale: float = 4.0,
        **base_options: Any,
    ) -> None:
        if isinstance(base, str):
            base = SAMPLERS.build(base, **base_options)
        elif base_options:
            raise ValueError(f"base options {sorted(base_options)} given with a built sampler; pass its name instead")
        if not isinstance(base, Sampler):
            raise TypeError(f"base must be a flowkit sampler or a sampler name, got {type(base).__name__}")
        if isinstance(base, InpaintingSampler):
            raise TypeError("base is already an InpaintingSampler; give one Known holding every constraint")
        if mode not in ("replace", "guide"):
            raise ValueError(f"mode must be 'replace' or 'guide', got {mode!r}")
        if not isinstance(known, Known):
            raise TypeError(f"known must be a flowkit.samplers.Known, got {type(known).__name__}")
        known = known.checked()
        if known.space is not None and mode != "guide":
            raise ValueError("known.space is set: values in another space can only be guided towards (mode='guide')")
        if base.needs == "score" and getattr(base, "sde", None) is None:
            raise ValueError(f"score sampler {type(base).__name__} has no .sde: its path through the values is unknown")
        self.base = base
        self.known = known
        self.mode = mode
        self.scale = check_nonnegative(scale, "scale")
        self.needs = base.needs  # type: ignore[misc]  (instance value of the class attribute)
        self.sde_type = base.sde_type  # type: ignore[misc]
        self._path: Optional[_Path] = None

    # -- the base's grid, start and step, with the given part put back on the path -------
    def grid(self) -> list[float]:
        return self.base.grid()

    def _steps_hint(self) -> Optional[int]:
        return self.base._steps_hint()

    def _project(self, z: torch.Tensor, t: float, last: bool) -> torch.Tensor:
        if self._path is None or self._path.known.space is not None:
            return z
        target = self._path.known.values if last else self._path.point(t, z)
        return torch.where(self._path.known.mask, target, z)

    def start(self, ctx: StepContext, z1: torch.Tensor) -> torch.Tensor:
        return self._project(self.base.start(ctx, z1), ctx.grid[0], last=False)

    def step(self, ctx: StepContext, z: torch.Tensor, t: float, t_next: float) -> StepOutput:
        out = self.base.step(ctx, z, t, t_next)
        z_next, denoised = out if isinstance(out, tuple) else (out, None)
        z_next = self._project(z_next, t_next, last=ctx.last)
        if denoised is not None:
            denoised = self._project(denoised, 0.0, last=True)
        return z_next, denoised

    def integrate(
        self,
        ctx: StepContext,
        z1: torch.Tensor,
        record: bool,
        callback: Optional[Callback] = None,
        bar: Any = None,
    ) -> RunOutput:
        if type(self.base).integrate is Sampler.integrate:
            return Sampler.integrate(self, ctx, z1, record, callback, bar)
        # the base owns its loop (torchdiffeq): only the model sees the path; the output is projected
        samples, states, times = self.base.integrate(ctx, z1, record, callback, bar)
        samples = self._project(samples, 0.0, last=True)
        if states is not None:
            states[-1] = samples
        return samples, states, times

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
        """As :meth:`Sampler.run`, with the given part held (``known.values`` batch = ``z1``'s)."""
        check_tensor(z1, "z1")
        known = self.known
        if known.space is None and known.values.shape != z1.shape:
            raise ValueError(f"known.values have shape {tuple(known.values.shape)} but z1 has {tuple(z1.shape)}")
        if known.values.shape[0] != z1.shape[0]:
            raise ValueError(f"known.values hold {known.values.shape[0]} rows but z1 has {z1.shape[0]}")
        known = Known(known.values.to(z1), known.mask.to(z1.device), known.space)
        self._path = path = _Path(self.base, known, z1)
        try:
            wrapped = _ConstrainedModel(model, path, self.mode, self.scale)
            result = super().run(wrapped, z1, cond, generator, record, callback=callback, progress=progress)
        finally:
            self._path = None
        self.base.nfe = result.nfe
        return result

    def __repr__(self) -> str:
        return f"InpaintingSampler({self.base!r}, mode={self.mode!r}, scale={self.scale})"
