"""flowkit.options: specs from signatures, dataclasses and mappings; one error type."""

from __future__ import annotations

import dataclasses
import inspect
from typing import Literal, Optional

import pytest

from flowkit.options import OptionError, OptionSpec, check_options, spec_from
from flowkit.train import TrainConfig


def make(
    steps: int,
    ratio: float = 1.0,
    mode: Literal["ode", "sde"] = "ode",
    label: Optional[str] = None,
    pair: tuple[float, float] = (0.0, 1.0),
    sizes: list[int] = [],  # noqa: B006 (the default is what the spec reader must see)
    *,
    flag: bool = False,
):
    return steps


@dataclasses.dataclass
class Settings:
    lr: float
    epochs: Optional[int] = None
    tags: tuple[str, ...] = ()
    mode: Literal["a", "b"] = "a"
    extra: dict = dataclasses.field(default_factory=dict)


def test_error_is_both_type_and_value_error():
    assert issubclass(OptionError, TypeError) and issubclass(OptionError, ValueError)


@pytest.mark.parametrize(
    "options, needle, option",
    [
        ({"steps": "3"}, "where: option 'steps' must be int, got str '3'", "steps"),
        ({"steps": True}, "option 'steps' must be int, got bool", "steps"),
        ({"steps": 1, "ratio": "x"}, "option 'ratio' must be float", "ratio"),
        ({"steps": 1, "mode": "rk"}, "option 'mode' must be one of 'ode', 'sde', got str 'rk'", "mode"),
        ({"steps": 1, "label": 3}, "option 'label' must be str or None", "label"),
        ({"steps": 1, "pair": [1.0]}, "option 'pair' must be a tuple of (float, float)", "pair"),
        ({"steps": 1, "pair": (1.0, "a")}, "option 'pair' must be a tuple of (float, float)", "pair"),
        ({"steps": 1, "sizes": [1, 2.5]}, "option 'sizes' must be a list of int", "sizes"),
        ({"steps": 1, "flag": 0}, "option 'flag' must be bool", "flag"),
        ({"stesp": 1}, "where: unknown option 'stesp' (did you mean 'steps'?); valid options: flag, label", "stesp"),
        ({}, "where: needs option(s) 'steps'", "steps"),
    ],
)
def test_signature_spec_refuses_with_named_option(options, needle, option):
    with pytest.raises(OptionError) as info:
        check_options(options, spec_from(make), where="where")
    assert needle in str(info.value) and info.value.option == option and info.value.where == "where"


def test_accepted_values_and_int_for_float():
    check_options(
        {"steps": 2, "ratio": 3, "mode": "sde", "label": None, "pair": [1, 2.0], "sizes": (1, 2), "flag": True},
        spec_from(make),
        where="x",
    )


@pytest.mark.parametrize("options", [{"steps": 1}, {"steps": 1, "nope": 2}, {"ratio": 2.0}, {"steps": 1, "flag": True}])
def test_unknown_and_missing_agree_with_the_real_call(options):
    """Names refused by the spec are exactly those Signature.bind refuses (independent reference)."""
    try:
        inspect.signature(make).bind(**options)
        binds = True
    except TypeError:
        binds = False
    try:
        check_options(options, spec_from(make))
        checks = True
    except OptionError:
        checks = False
    assert binds == checks


def test_dataclass_spec_reads_fields_defaults_and_string_annotations():
    spec = spec_from(Settings)
    assert spec.required == frozenset({"lr"}) and spec.defaults["extra"] == {} and not spec.open
    assert spec.annotations["epochs"] == Optional[int]  # resolved although this module uses string annotations
    with pytest.raises(OptionError, match="option 'tags' must be a tuple of str"):
        check_options({"lr": 1, "tags": ["a", 2]}, spec, where="s")
    with pytest.raises(OptionError, match="option 'extra' must be dict"):
        check_options({"lr": 1, "extra": 3}, spec, where="s")


def test_mapping_spec_with_strings_defaults_and_required():
    spec = spec_from({"lr": "float", "mode": "Literal['x', 'y']", "n": int}, defaults={"n": 3}, required=["lr"])
    assert spec.defaults == {"n": 3} and spec.required == {"lr"}
    check_options({"lr": 1e-3, "mode": "y"}, spec, where="stage2.train")
    with pytest.raises(OptionError, match=r"^stage2.train: option 'mode' must be one of 'x', 'y', got str 'z'$"):
        check_options({"lr": 1e-3, "mode": "z"}, spec, where="stage2.train")
    with pytest.raises(OptionError, match=r"^stage2.train: needs option\(s\) 'lr'$"):
        check_options({}, spec, where="stage2.train")
    with pytest.raises(TypeError, match="mapping spec only"):
        spec_from(make, required=["steps"])


def test_unresolvable_annotation_is_unchecked_but_others_still_checked():
    def f(a: "NotAName" = None, b: "int" = 1): ...  # noqa: F821

    spec = spec_from(f)
    check_options({"a": object()}, spec)
    with pytest.raises(OptionError, match="option 'b' must be int"):
        check_options({"b": "1"}, spec)


def test_var_keyword_and_builtins_are_open():
    def anything(x: int = 1, **kwargs): ...

    assert spec_from(anything).open
    check_options({"whatever": 1}, spec_from(anything))
    with pytest.raises(OptionError):
        check_options({"x": "1"}, spec_from(anything))
    assert spec_from(min).open and spec_from(dict).open  # no signature; **kwargs
    assert spec_from(OptionSpec({"a": int})) == OptionSpec({"a": int})


def test_train_config_reports_through_option_error(tmp_path):
    with pytest.raises(OptionError, match=r"TrainConfig: option 'max_steps' must be int or None, got float 2.5"):
        TrainConfig(max_steps=2.5)
    with pytest.raises(OptionError, match=r"cfg: unknown option 'lrr' \(did you mean 'lr'\?\)"):
        TrainConfig.from_dict({"lrr": 1.0}, source="cfg")
    with pytest.raises(OptionError, match="option 'betas' must be a tuple of"):
        TrainConfig(betas=(0.9,))


def test_specs_combine_without_fake_signatures():
    """The shapes a config layer needs: train settings = a dataclass's fields plus a few of a function's."""

    def train_fn(model, data, epochs: Optional[int] = None, windows_per_clip: int = 4, *, log: bool = False): ...

    spec = spec_from(Settings).merge(spec_from(train_fn).only("epochs", "windows_per_clip", "nope"))
    assert spec.names() == ["epochs", "extra", "lr", "mode", "tags", "windows_per_clip"]
    assert spec.required == {"lr"} and spec.defaults["epochs"] is None and not spec.open
    check_options({"lr": 1, "windows_per_clip": 2}, spec, where="stage1.train")
    with pytest.raises(OptionError, match=r"^stage1.train: option 'windows_per_clip' must be int, got str"):
        check_options({"lr": 1, "windows_per_clip": "2"}, spec, where="stage1.train")
    tunable = spec_from(train_fn).without("model", "data")
    assert tunable.names() == ["epochs", "log", "windows_per_clip"] and tunable.required == frozenset()
    with pytest.raises(OptionError, match="unknown option 'model'"):
        check_options({"model": 1}, tunable)
