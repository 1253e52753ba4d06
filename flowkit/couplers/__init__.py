"""Couplers: pair a batch of data latents z0 with a batch of noise z1.

Choose one by name::

    import flowkit
    coupler = flowkit.couplers.build("exact_ot")
    z0, z1 = coupler.pair(z0, z1)            # rows matched
    z0, z1, y = coupler.pair(z0, z1, y0=y)   # paired within each label

Built-in: ``random`` (independent pairs), ``exact_ot`` (exact squared-Euclidean
assignment), ``ctransform_ot`` (the DSDFM paper's c-transform semi-dual with L-BFGS).
"""

from flowkit.couplers._registry import COUPLERS, register
from flowkit.couplers.base import Coupler, squared_distances

names = COUPLERS.names
build = COUPLERS.build
get = COUPLERS.get

from flowkit.couplers import ctransform, exact, random_pairing  # noqa: E402,F401  (registers built-ins)

__all__ = ["Coupler", "COUPLERS", "build", "get", "names", "register", "squared_distances"]
