"""Which sampler fits which objective, decided by what each one declares.

An objective declares what its model predicts, in the class attribute ``predicts``:

* ``"drift"``: a velocity ``v(z, t)`` of the path from data (t = 0) to noise (t = 1)
  (``derode``); every ODE sampler and ``divsde`` / ``drift_sde`` integrate it;
* ``"score"``: ``grad log p_t`` under the forward SDE the objective holds as ``.sde``
  (``dsm_vp``, ``dsm_ve``).

A sampler declares what it needs, in the class attributes ``needs`` (``"drift"`` or
``"score"``) and, for a score sampler, ``sde_type`` (the :class:`flowkit.sde.SDE` family
it integrates; it takes the SDE object itself as its ``sde`` option). Anything that
declares nothing (a plug-in written before these declarations) counts as a drift
objective or a drift sampler, the contract ``model(z, t, cond) -> velocity`` they share.

:func:`build_sampler` hands the objective's OWN SDE object to a score sampler, so the
reverse process is the one that was trained (no copying of ``beta_*`` / ``sigma_*`` by
name).

Example:
    >>> import flowkit
    >>> from flowkit.fit import build_sampler, check_fit, fitting_samplers
    >>> dsm = flowkit.objectives.build("dsm_ve", sigma_max=12.0)
    >>> fitting_samplers(dsm)
    ['ve_sde']
    >>> build_sampler("ve_sde", dsm, steps=100).sde is dsm.sde
    True
    >>> check_fit(dsm, "euler")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: sampler 'euler' integrates a drift, but objective 'dsm_ve' predicts a score under VESDE; ...
"""

from __future__ import annotations

from typing import Any, Optional

import flowkit.objectives
import flowkit.samplers
from flowkit.sde import SDE

__all__ = ["build_sampler", "check_fit", "fitting_samplers", "prediction", "requirement"]

DRIFT = "drift"
SCORE = "score"
_KINDS = (DRIFT, SCORE)


def _objective(objective: Any) -> Any:
    if isinstance(objective, str):
        return flowkit.objectives.build(objective)
    return objective


def _objective_name(objective: Any) -> str:
    cls = objective if isinstance(objective, type) else type(objective)
    for entry in flowkit.objectives.OBJECTIVES.entries():
        if entry.factory is cls:
            return entry.name
    return cls.__name__


def _sampler_factory(sampler: Any) -> tuple[str, Any]:
    """(name, class or factory) of a sampler given by name, class or instance."""
    if isinstance(sampler, str):
        return sampler, flowkit.samplers.get(sampler)
    factory = sampler if isinstance(sampler, type) or not hasattr(sampler, "sample") else type(sampler)
    for entry in flowkit.samplers.SAMPLERS.entries():
        if entry.factory is factory:
            return entry.name, factory
    return getattr(factory, "__name__", repr(factory)), factory


def prediction(objective: Any) -> tuple[str, Optional[Any]]:
    """What ``objective``'s model predicts: ``("drift", None)`` or ``("score", sde)``.

    Args:
        objective: an objective (instance), or a registered name (built with defaults).

    Raises:
        ValueError: a declaration other than "drift"/"score", or a score objective
            without an ``sde``.
    """
    objective = _objective(objective)
    kind = getattr(objective, "predicts", DRIFT)
    if kind not in _KINDS:
        raise ValueError(f"objective {_objective_name(objective)!r} declares predicts={kind!r}; use 'drift' or 'score'")
    if kind == DRIFT:
        return DRIFT, None
    sde = getattr(objective, "sde", None)
    if sde is None:
        raise ValueError(f"objective {_objective_name(objective)!r} predicts a score but has no .sde")
    return SCORE, sde


def requirement(sampler: Any) -> tuple[str, Optional[type]]:
    """What a sampler needs: ``("drift", None)`` or ``("score", sde_type)``.

    Args:
        sampler: a registered name, a sampler class (or factory) or an instance.

    Raises:
        ValueError: a declaration other than "drift"/"score".
    """
    name, factory = _sampler_factory(sampler)
    kind = getattr(factory, "needs", DRIFT)
    if kind not in _KINDS:
        raise ValueError(f"sampler {name!r} declares needs={kind!r}; use 'drift' or 'score'")
    if kind == DRIFT:
        return DRIFT, None
    return SCORE, getattr(factory, "sde_type", None) or SDE


def _fits(pred: tuple[str, Optional[Any]], req: tuple[str, Optional[type]]) -> bool:
    if pred[0] != req[0]:
        return False
    return pred[0] == DRIFT or isinstance(pred[1], req[1])


def fitting_samplers(objective: Any) -> list[str]:
    """Sorted names of the registered samplers (plug-ins included) that fit ``objective``.

    Broken plug-ins are left out (they cannot be built).
    """
    pred = prediction(objective)
    return [e.name for e in flowkit.samplers.SAMPLERS.entries() if _fits(pred, requirement(e.factory))]


def _describe_prediction(pred: tuple[str, Optional[Any]]) -> str:
    return "a drift" if pred[0] == DRIFT else f"a score under {type(pred[1]).__name__}"


def _describe_requirement(req: tuple[str, Optional[type]]) -> str:
    return "a drift" if req[0] == DRIFT else f"a score under {req[1].__name__}"


def check_fit(objective: Any, sampler: Any) -> None:
    """Refuse a sampler that cannot integrate what ``objective``'s model predicts.

    Args:
        objective: an objective instance or registered name.
        sampler: a registered sampler name, class or instance.

    Raises:
        ValueError: one line naming both, what each one deals in, and the registered
            samplers that fit.
    """
    objective = _objective(objective)
    pred, req = prediction(objective), requirement(sampler)
    if _fits(pred, req):
        return
    name, _ = _sampler_factory(sampler)
    fit = ", ".join(fitting_samplers(objective)) or "(none registered)"
    raise ValueError(
        f"sampler {name!r} integrates {_describe_requirement(req)}, but objective {_objective_name(objective)!r} "
        f"predicts {_describe_prediction(pred)}; samplers that fit: {fit}"
    )


def build_sampler(name: str, objective: Any, **options: Any) -> Any:
    """Build the registered sampler ``name`` for ``objective``'s model.

    A score sampler receives the objective's SDE object as its ``sde`` option.

    Args:
        name: registered sampler name.
        objective: an objective instance or registered name.
        **options: the sampler's other options (checked as by ``samplers.build``).

    Returns:
        The sampler.

    Raises:
        ValueError: the pair does not fit (see :func:`check_fit`), or ``options`` carries
            an ``sde`` other than the objective's.
        KeyError: unknown sampler name.
        flowkit.options.OptionError: a bad option.
    """
    objective = _objective(objective)
    check_fit(objective, name)
    pred = prediction(objective)
    if pred[0] == SCORE:
        given = options.get("sde", pred[1])
        if given is not pred[1]:
            raise ValueError(
                f"sampler {name!r}: sde option differs from objective {_objective_name(objective)!r}'s own SDE"
            )
        options["sde"] = pred[1]
    return flowkit.samplers.build(name, **options)
