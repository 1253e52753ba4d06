"""flowkit.tomlio: the one TOML writer reads back equal through tomllib; NaN/inf refused."""

from __future__ import annotations

import math
import tomllib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flowkit import tomlio
from flowkit.options import OptionError
from flowkit.train import TrainConfig

keys = st.text(min_size=0, max_size=8)
scalars = (
    st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**63 - 1)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=12)
)
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4), max_leaves=8)
tables = st.recursive(
    st.dictionaries(keys, values, max_size=4),
    lambda inner: st.dictionaries(keys, inner | values, max_size=4),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(tables)
def test_round_trip_through_tomllib(data):
    assert tomllib.loads(tomlio.dumps(data)) == data


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -math.inf])
def test_nan_and_inf_refused_naming_the_key(tmp_path, bad):
    out = tmp_path / "c.toml"
    with pytest.raises(OptionError, match=r"^stage2\.train\.lr: .* cannot be written to TOML") as info:
        tomlio.dump({"stage2": {"train": {"lr": bad}}}, out)
    assert info.value.option == "lr" and info.value.where == "stage2.train"
    assert not out.exists() and not list(tmp_path.iterdir())  # nothing half-written
    with pytest.raises(OptionError, match=r"^a\[1\]: nan"):
        tomlio.dumps({"a": [1.0, float("nan")]})


def test_other_refusals_and_none_dropped():
    with pytest.raises(OptionError, match="64-bit"):
        tomlio.dumps({"n": 2**63})
    with pytest.raises(OptionError, match="keys must be strings"):
        tomlio.dumps({1: 2})
    with pytest.raises(OptionError, match="cannot write object"):
        tomlio.dumps({"t": {"x": object()}})
    assert tomllib.loads(tomlio.dumps({"a": None, "t": {"b": None}})) == {"t": {}}


def test_load_names_file_line_and_train_config_uses_it(tmp_path):
    bad = tmp_path / "broken.toml"
    bad.write_text("a = 1\nb = = 2\n")
    with pytest.raises(ValueError, match=r"broken\.toml: invalid TOML: .*line 2"):
        tomlio.load(bad)
    with pytest.raises(ValueError, match=r"broken\.toml: invalid TOML"):
        TrainConfig.load(bad)
    cfg = TrainConfig(max_steps=1)
    cfg.lr_min = float("nan")  # past validation: the writer is the last guard
    with pytest.raises(OptionError, match=r"lr_min: nan cannot be written"):
        cfg.save(tmp_path / "c.toml")
    assert not (tmp_path / "c.toml").exists()
