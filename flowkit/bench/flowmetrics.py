"""Metrics of the toy benchmark: exact empirical W2 and the straightness of a learned flow.

Example:
    >>> import torch
    >>> x = torch.randn(50, 2)
    >>> round(wasserstein2(x, x + torch.tensor([3.0, 4.0])), 6)   # a translation by (3, 4)
    5.0
"""

from __future__ import annotations

from typing import Optional

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from flowkit import samplers
from flowkit.checks import check_positive_int, check_tensor
from flowkit.types import DriftModel


def wasserstein2(x: torch.Tensor, y: torch.Tensor) -> float:
    """Exact W2 between two empirical measures with equally many points.

    sqrt(mean squared distance of the optimal one-to-one matching), the matching found by
    scipy's ``linear_sum_assignment`` on the float64 squared-distance matrix (with equal
    sizes and uniform weights the optimal plan is a permutation).

    Args:
        x: (N, D) points.
        y: (N, D) points.

    Returns:
        W2 as a float.

    Raises:
        ValueError: shapes differ, not 2-D, or non-finite values.
    """
    check_tensor(x, "x", min_dim=2)
    check_tensor(y, "y", min_dim=2)
    if x.dim() != 2 or x.shape != y.shape:
        raise ValueError(f"x and y must be (N, D) of the same shape, got {tuple(x.shape)} and {tuple(y.shape)}")
    a = x.detach().cpu().double().numpy()
    b = y.detach().cpu().double().numpy()
    # squared distances by broadcasting (not the |a|^2 + |b|^2 - 2ab expansion): exact to
    # float64 rounding, which keeps a W2 of 0 at 0
    cost = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
    rows, cols = linear_sum_assignment(cost)
    return float(np.sqrt(cost[rows, cols].mean()))


def straightness(
    model: DriftModel,
    z1: torch.Tensor,
    steps: int = 100,
    cond: Optional[torch.Tensor] = None,
) -> tuple[float, torch.Tensor]:
    """Straightness of the learned ODE flow (Liu et al., Rectified Flow, 2022).

    S = integral_0^1 E || (z1 - z0) - v(z_t, t) ||^2 dt along the model's own trajectory
    z_t from z1 (t = 1) to z0 (t = 0), discretised with ``steps`` Euler steps: the mean
    over the grid times of the squared norm (summed over coordinates, averaged over
    points). 0 means every path is a straight line travelled at constant speed, which is
    what makes 1-step sampling exact.

    Args:
        model: ``model(z, t, cond)`` velocity, t of shape (B,).
        z1: (B, D) start points at t = 1.
        steps: Euler steps.
        cond: optional conditioning passed to the model.

    Returns:
        (S, trajectory) with trajectory of shape (steps + 1, B, D), z1 first.
    """
    check_positive_int(steps, "steps")
    res = samplers.build("euler", steps=steps).run(model, z1, cond=cond, record=True)
    traj, times = res.trajectory, res.times
    displacement = traj[0] - traj[-1]
    total = 0.0
    with torch.no_grad():
        for k in range(steps):
            t = torch.full((z1.shape[0],), float(times[k]), dtype=z1.dtype, device=z1.device)
            v = model(traj[k], t, cond)
            total += float((displacement - v).pow(2).sum(-1).mean())
    return total / steps, traj
