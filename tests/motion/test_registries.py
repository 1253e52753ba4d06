"""Every name table is a flowkit Registry: one unknown-name error, built-ins that stay."""

from __future__ import annotations

import subprocess
import sys

import pytest

import flowkit.samplers
from flowkit.registry import Registry, UnknownNameError
from flowkit_motion.ablation.spec import SCALES, check_samplers
from flowkit_motion.data.datasets import DATASETS, load_dataset
from flowkit_motion.eval.registry import EVALUATORS, load_evaluator
from flowkit_motion.method.config import ConfigError, load_config
from flowkit_motion.vqvae.presets import PRESETS, get_preset


def test_registering_a_dataset_before_the_first_lookup_keeps_the_built_ins():
    # a fresh interpreter: the first thing it does with the table is register its own loader
    code = (
        "from flowkit_motion.data import register_dataset, dataset_names\n"
        "register_dataset('my-mocap')(lambda split='all', root=None: None)\n"
        "print(','.join(dataset_names()))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().split(",") == sorted(
        ["my-mocap", "bandai-namco-1", "bandai-namco-2", "bvh-folder", "humanact12", "humanml3d"]
    )


@pytest.mark.parametrize(
    "lookup, kind, bad, close",
    [
        (lambda n: load_dataset(n), "dataset", "bandai-namco-3", "bandai-namco-2"),
        (lambda n: load_evaluator(n, log=None), "evaluator", "humanact21", "humanact12"),
        (get_preset, "VQ-VAE preset", "cpu-quik", "cpu-quick"),
        (lambda n: SCALES[n], "ablation scale", "tiyn", "tiny"),
        (flowkit.samplers.get, "sampler", "eulr", "euler"),
    ],
)
def test_every_table_refuses_an_unknown_name_the_same_way(lookup, kind, bad, close):
    with pytest.raises(UnknownNameError) as info:
        lookup(bad)
    assert isinstance(info.value, KeyError) and isinstance(info.value, ValueError)
    assert str(info.value).startswith(f"unknown {kind} {bad!r}; did you mean {close!r}? available: ")


def test_the_same_text_through_configs_and_command_options():
    with pytest.raises(ConfigError, match=r"^unknown config 'dsdfn'; did you mean 'dsdfm'\? available: "):
        load_config("dsdfn")
    with pytest.raises(ValueError, match=r"^--samplers: unknown sampler 'eulr'; did you mean 'euler'\? available: "):
        check_samplers(["eulr"])


def test_the_motion_tables_are_registries_with_their_built_ins():
    for table in (DATASETS, EVALUATORS, PRESETS, SCALES):
        assert isinstance(table, Registry)
    assert {"paper", "cpu-quick"} <= set(PRESETS) and PRESETS["paper"].batch_size == 128
    assert set(EVALUATORS) == {"bandai-namco-1", "bandai-namco-2", "bvh-folder", "humanact12"}
    assert set(SCALES) == {"tiny", "cpu-quick", "paper"}
    with pytest.raises(TypeError, match="values, not factories"):
        PRESETS.build("paper")
