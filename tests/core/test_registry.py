"""flowkit.registry.Registry: registration, look-up errors, option checking; the built-in registries."""

from __future__ import annotations

import inspect
import typing
from typing import Literal, Optional

import pytest

import flowkit
from flowkit.options import check_options, spec_from
from flowkit.registry import BUILTIN, Registry


@pytest.fixture
def reg() -> Registry:
    r = Registry(None, "widget")

    @r.register("gear")
    class Gear:
        def __init__(
            self,
            teeth: int = 10,
            ratio: float = 1.0,
            greased: bool = False,
            label: Optional[str] = None,
            mode: Literal["fast", "slow"] = "fast",
        ) -> None:
            if teeth < 1:
                raise ValueError(f"teeth must be >= 1, got {teeth}")
            self.teeth, self.ratio, self.greased, self.label, self.mode = teeth, ratio, greased, label, mode

    @r.register("wheel")
    def make_wheel(radius: float, spokes: int = 3):
        return ("wheel", radius, spokes)

    return r


def test_register_build_and_entries(reg):
    assert reg.names() == ["gear", "wheel"] and "gear" in reg and "nope" not in reg
    g = reg.build("gear", teeth=12, ratio=2, greased=True, label="x", mode="slow")
    assert (g.teeth, g.ratio, g.greased, g.label, g.mode) == (12, 2, True, "x", "slow")
    assert reg.build("wheel", radius=1.5) == ("wheel", 1.5, 3)  # plain functions are factories too
    assert [(e.name, e.source) for e in reg.entries()] == [("gear", BUILTIN), ("wheel", BUILTIN)]
    assert reg.get("wheel")(2.0, 4) == ("wheel", 2.0, 4)
    assert reg.broken() == []


def test_unknown_name_lists_available_and_closest(reg):
    with pytest.raises(KeyError) as info:
        reg.get("gaer")
    msg = str(info.value)
    assert "'gaer'" in msg and "did you mean 'gear'" in msg and "gear, wheel" in msg
    with pytest.raises(KeyError, match="available: gear, wheel"):
        reg.build("zzz")
    with pytest.raises(KeyError, match="(none)"):
        Registry(None, "thing").get("a")


@pytest.mark.parametrize(
    "options, needle",
    [
        ({"teeth": "10"}, "'teeth' must be int, got str"),
        ({"teeth": True}, "'teeth' must be int"),  # bool is an int subclass, but not an int option
        ({"teeth": 2.0}, "'teeth' must be int"),
        ({"ratio": "1"}, "'ratio' must be float"),
        ({"greased": 1}, "'greased' must be bool"),
        ({"label": 3}, "'label' must be str or None"),
        ({"mode": "medium"}, "'mode' must be one of 'fast', 'slow'"),
        ({"tooth": 3}, "unknown option 'tooth' (did you mean 'teeth'?)"),
    ],
)
def test_bad_options_raise_type_error_naming_option(reg, options, needle):
    with pytest.raises(TypeError) as info:
        reg.build("gear", **options)
    assert needle in str(info.value) and "widget 'gear'" in str(info.value)


def test_values_are_the_factorys_job_and_required_options_are_named(reg):
    with pytest.raises(ValueError, match="teeth"):
        reg.build("gear", teeth=0)
    with pytest.raises(TypeError, match="needs option\\(s\\) 'radius'"):
        reg.build("wheel")
    assert reg.build("gear", ratio=3).ratio == 3  # an int is a fine float


def test_duplicates_refused_same_object_harmless(reg):
    gear = reg.get("gear")
    assert reg.register("gear", gear) is gear  # a module imported twice re-registers itself
    with pytest.raises(ValueError, match="'gear' is already registered \\(from built-in\\)"):
        reg.register("gear", lambda: None)
    with pytest.raises(ValueError, match="non-empty string"):
        reg.register("")
    with pytest.raises(TypeError, match="callable"):
        reg.register("bolt", 42)
    assert reg.names() == ["gear", "wheel"]


def test_var_keyword_factory_accepts_any_option():
    def anything(**kwargs):
        return kwargs

    check_options({"whatever": 1}, spec_from(anything), "x")


def test_global_registries_have_builtins_and_suggest():
    assert {"random", "exact_ot", "ctransform_ot"} <= set(flowkit.couplers.names())
    assert {"mlp", "transformer"} <= set(flowkit.drifts.names())
    assert {"euler", "adaptive", "divsde", "vp_sde", "ve_sde"} <= set(flowkit.samplers.names())
    with pytest.raises(KeyError, match="did you mean 'euler'"):
        flowkit.samplers.build("eulr")
    with pytest.raises(TypeError, match="'steps'"):
        flowkit.samplers.build("euler", steps="10")
    with pytest.raises(ValueError, match="steps"):
        flowkit.samplers.build("euler", steps=-1)
    assert (flowkit.couplers.COUPLERS.group, flowkit.drifts.DRIFTS.group, flowkit.samplers.SAMPLERS.group) == (
        "flowkit.couplers",
        "flowkit.drifts",
        "flowkit.samplers",
    )


def _all_registries():
    from flowkit.cli import registries

    return [reg for _, reg in registries()]


def test_every_builtin_takes_annotated_keyword_options():
    """The contract build() relies on: keyword options with resolvable type hints."""
    problems = []
    for registry in _all_registries():
        for entry in registry.entries():
            if entry.source != BUILTIN:
                continue
            target = entry.factory.__init__ if inspect.isclass(entry.factory) else entry.factory
            hints = typing.get_type_hints(target)
            for name, p in inspect.signature(target).parameters.items():
                if name == "self" or p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL):
                    continue
                if p.kind is p.POSITIONAL_ONLY:
                    problems.append(f"{registry.kind} {entry.name}: {name} is positional-only")
                if name not in hints:
                    problems.append(f"{registry.kind} {entry.name}: option {name} has no type hint")
    assert problems == []
