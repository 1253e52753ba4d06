"""Drift networks ``model(z, t, cond=None)`` with per-sample times ``t`` of shape (B,).

::

    net = flowkit.drifts.build("mlp", dim=2)
    v = net(z, torch.rand(z.shape[0]))

Built-in: ``mlp`` (vectors (B, D)) and ``transformer`` (token sequences (B, L, D)), both
with optional class conditioning and a null class for classifier-free guidance.
"""

from flowkit.drifts._registry import DRIFTS, register

names = DRIFTS.names
build = DRIFTS.build
get = DRIFTS.get

from flowkit.drifts import mlp, transformer  # noqa: E402,F401  (registers built-ins)

__all__ = ["DRIFTS", "build", "get", "names", "register"]
