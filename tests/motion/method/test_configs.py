"""Method configurations: loading, profiles, overrides, validation errors and round trips."""

from __future__ import annotations

import tomllib

import pytest
import torch

from flowkit_motion.cli import main as cli_main
from flowkit_motion.method.config import (
    available_configs,
    dumps,
    load_config,
    profiles_of,
    save_config,
    set_key,
)
from flowkit_motion.method.latents import LatentStats, max_pairwise_distance, resolve_auto_options
from flowkit_motion.method.rundir import read_run_config
from flowkit_motion.method.schema import ConfigError
from flowkit_motion.method.stage2 import train_config
from flowkit_motion.method.validate import preflight

METHODS = ["dsdfm", "vpsde", "vesde", "fm-random", "ot-nocl"]


def test_every_method_ships_and_validates_with_every_profile():
    assert set(METHODS) <= set(available_configs())
    for name in METHODS:
        profiles = profiles_of(name)
        assert {"paper", "cpu-quick", "tiny"} <= set(profiles)
        for profile in [None, *profiles]:
            cfg = load_config(name, profile=profile)  # deep: registry options checked against factories
            assert cfg["method"]["name"] == name
            assert cfg["method"]["profile"] == (profile or "base")


def test_baselines_are_dsdfm_with_named_parts_changed():
    dsdfm = load_config("dsdfm")
    assert dsdfm["stage2"]["coupler"] == {"name": "exact_ot"}
    assert dsdfm["stage2"]["objective"] == {"name": "derode", "lambda_cl": 0.3, "consistency": "stopgrad"}
    assert dsdfm["stage2"]["sampler"] == {"name": "divsde", "steps": 100, "eta": 0.1}
    expected = {
        "vpsde": ("random", "dsm_vp", "vp_sde"),
        "vesde": ("random", "dsm_ve", "ve_sde"),
        "fm-random": ("random", "derode", "euler"),
        "ot-nocl": ("exact_ot", "derode", "divsde"),
    }
    for name, (coupler, objective, sampler) in expected.items():
        cfg = load_config(name)
        s2 = cfg["stage2"]
        assert (s2["coupler"]["name"], s2["objective"]["name"], s2["sampler"]["name"]) == (coupler, objective, sampler)
        # everything outside the swapped parts is inherited unchanged
        assert cfg["data"] == dsdfm["data"] and cfg["stage1"] == dsdfm["stage1"]
        assert s2["drift"] == dsdfm["stage2"]["drift"] and s2["train"] == dsdfm["stage2"]["train"]
    assert load_config("fm-random")["stage2"]["objective"]["lambda_cl"] == 0.0
    assert load_config("ot-nocl")["stage2"]["objective"] == {
        "name": "derode",
        "lambda_cl": 0.0,
        "consistency": "stopgrad",
    }
    # a replaced objective does not inherit the old entry's options
    assert "lambda_cl" not in load_config("vpsde")["stage2"]["objective"]


def test_profile_overrides_apply_and_unknown_profile_is_named():
    base = load_config("dsdfm")
    quick = load_config("dsdfm", profile="cpu-quick")
    assert base["stage1"]["preset"] == "paper" and quick["stage1"]["preset"] == "cpu-quick"
    assert quick["stage2"]["drift"]["width"] < base["stage2"]["drift"]["width"]
    # profiles of the parent apply to an extending config, under its own parts
    vp = load_config("vpsde", profile="tiny")
    assert vp["stage2"]["sampler"] == {"name": "vp_sde", "steps": 10}
    with pytest.raises(ConfigError, match=r"no profile 'cpu-quik' \(did you mean 'cpu-quick'\?\)"):
        load_config("dsdfm", profile="cpu-quik")


def test_overrides_types_and_section_replacement():
    cfg = load_config("dsdfm", overrides=["stage2.sampler.eta=1", "data.window=30", "stage2.snap_to_codebook=true"])
    assert cfg["stage2"]["sampler"]["eta"] == 1 and cfg["data"]["window"] == 30
    assert cfg["stage2"]["snap_to_codebook"] is True
    cfg = load_config("dsdfm", overrides=["stage2.sampler.name=euler", "stage2.sampler.steps=1"])
    assert cfg["stage2"]["sampler"] == {"name": "euler", "steps": 1}
    cfg = load_config("dsdfm", overrides=["stage2.coupler.name=ctransform_ot", "stage2.objective.lambda_cl=1.0"])
    assert cfg["stage2"]["coupler"] == {"name": "ctransform_ot"} and cfg["stage2"]["objective"]["lambda_cl"] == 1.0
    assert load_config("dsdfm", cond="none", data="bandai-namco-2")["data"]["cond"] == "none"


@pytest.mark.parametrize(
    "override, message",
    [
        ("stage2.latnt=z", r"unknown config key 'stage2.latnt' \(did you mean 'stage2.latent'\?\)"),
        ("stage2.sampler.stesp=3", r"unknown option 'stesp' \(did you mean 'steps'\?\)"),
        ("stage2.train.epoch=3", r"unknown option 'epoch' \(did you mean 'epochs'\?\)"),
        ("stage2.coupler.name=exact", r"unknown coupler 'exact'; did you mean 'exact_ot'\?"),
        ("data.window=sixty", r"'data.window' must be int, got str"),
        ("data.cond=action-label", r"'data.cond' must be one of"),
        ("stage2.sampler.steps=2.5", r"option 'steps' must be int"),
        (
            'stage1.model.temporal="lstm"',
            r"\[stage1.model\]: option 'temporal' must be one of 'gru', 'gru-latent', 'conv'",
        ),
        ('stage1.model.hidden="wide"', r"\[stage1.model\]: option 'hidden' must be int"),
        ("stage2.drift.dim=4", r"'stage2.drift.dim' is set by the pipeline"),
        (
            "stage2.objective.name=dsm_vp",
            r"incompatible config: sampler 'divsde' integrates a drift, but objective 'dsm_vp' "
            r"predicts a score under VPSDE; samplers that fit: vp_sde",
        ),
        ("stage2.train.pool_steps=2.5", r"\[stage2.train\]: option 'pool_steps' must be int, got float 2.5"),
        (
            "stage2.coupler.pool_steps=4",
            r"'stage2.coupler.pool_steps' is a training option",
        ),
        ("stage2.sampler", r"must look like key.path=value"),
        ("stage2=1", r"is a section"),
    ],
)
def test_bad_overrides_name_the_key(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config("dsdfm", overrides=[override])


def test_pool_steps_is_a_stage2_train_key_checked_before_training():
    cfg = load_config("dsdfm", profile="tiny", overrides=["stage2.train.pool_steps=4"])
    preflight(cfg)
    assert train_config(cfg).pool_steps == 4
    with pytest.raises(ConfigError, match=r"\[stage2.train\] pool_steps must be a positive integer, got 0"):
        preflight(load_config("dsdfm", profile="tiny", overrides=["stage2.train.pool_steps=0"]))


def test_unknown_config_name_lists_the_shipped_ones(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown config 'dsdfn'; did you mean 'dsdfm'\? available: dsdfm"):
        load_config("dsdfn")
    bad = tmp_path / "bad.toml"
    bad.write_text('extends = "dsdfm"\n[stage2]\nlatentt = "z"\n')
    with pytest.raises(ConfigError, match=r"unknown config key 'stage2.latentt' \(did you mean 'stage2.latent'\?\)"):
        load_config(bad)
    broken = tmp_path / "broken.toml"
    broken.write_text("[data\nname = 1\n")
    with pytest.raises(ConfigError, match="broken.toml: invalid TOML"):
        load_config(broken)


def test_resolved_config_round_trips_through_toml(tmp_path):
    cfg = load_config("vesde", profile="cpu-quick", overrides=["stage2.train.lr=3e-05", 'data.root="/x y/é"'])
    text = dumps(cfg)
    assert tomllib.loads(text) == cfg
    save_config(cfg, tmp_path / "config.toml")
    assert read_run_config(tmp_path) == cfg
    # a saved resolved config is itself a loadable config with the same content
    again = load_config(tmp_path / "config.toml")
    assert {k: v for k, v in again.items() if k != "method"} == {k: v for k, v in cfg.items() if k != "method"}
    with pytest.raises(FileNotFoundError, match="is not a flowkit_motion run"):
        read_run_config(tmp_path / "..")


def test_set_key_refuses_unknown_top_level_and_keeps_types():
    cfg = load_config("dsdfm", deep=False)
    with pytest.raises(ConfigError, match="unknown config key 'stage3.x'"):
        set_key(cfg, "stage3.x=1")
    set_key(cfg, "stage2.objective.lambda_cl=1")  # registry option: type checked by validate()
    assert cfg["stage2"]["objective"]["lambda_cl"] == 1


def test_vesde_sigma_max_auto_is_the_largest_latent_distance():
    # three latents on a line: distances 3, 4 and 7 (independent closed form)
    z = torch.zeros(3, 1, 2)
    z[1, 0, 0] = 3.0
    z[2, 0, 0] = -4.0
    assert max_pairwise_distance(z) == pytest.approx(7.0)
    cfg = resolve_auto_options(load_config("vesde"), z)
    assert cfg["stage2"]["objective"]["sigma_max"] == pytest.approx(7.0)
    assert cfg["stage2"]["sampler"]["sigma_max"] == pytest.approx(7.0)


def test_latent_stats_normalise_per_channel_and_invert():
    g = torch.Generator().manual_seed(0)
    z = torch.randn(500, 6, 4, generator=g) * torch.tensor([1.0, 2.0, 5.0, 0.1]) + torch.tensor([3.0, -1.0, 0.0, 7.0])
    stats = LatentStats.fit(z, "channel")
    zn = stats.normalize(z)
    assert torch.allclose(zn.mean(dim=(0, 1)), torch.zeros(4), atol=1e-4)
    assert torch.allclose(zn.std(dim=(0, 1)), torch.ones(4), atol=1e-4)
    assert torch.allclose(stats.denormalize(zn), z, atol=1e-4)
    tok = LatentStats.fit(z, "token")
    assert tok.mean.shape == (6, 4)
    again = LatentStats.from_state_dict(stats.state_dict())
    assert torch.equal(again.mean, stats.mean) and again.mode == "channel"
    with pytest.raises(ValueError, match="non-empty"):
        LatentStats.fit(torch.zeros(0, 6, 4))


def test_cli_reports_config_errors_in_one_line(tmp_path, capsys):
    code = cli_main(["train", "--config", "dsdfm", "--set", "stage2.samplr.steps=3", "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 2
    assert "unknown config key 'stage2.samplr.steps'" in err and "stage2.sampler" in err
    assert not (tmp_path / "r").exists()
    code = cli_main(["sample", "--run", str(tmp_path / "missing"), "--out", str(tmp_path / "s.npz")])
    assert code == 2 and "does not exist" in capsys.readouterr().err


def test_stage1_profile_is_the_deprecated_spelling_of_stage1_preset(tmp_path):
    with pytest.warns(DeprecationWarning, match="'stage1.profile' is deprecated; use 'stage1.preset'"):
        cfg = load_config("dsdfm", profile="tiny", overrides=["stage1.profile=paper"])
    assert cfg["stage1"]["preset"] == "paper" and "profile" not in cfg["stage1"]
    old = tmp_path / "old.toml"
    old.write_text('extends = "dsdfm"\n[stage1]\nprofile = "cpu-quick"\n')
    with pytest.warns(DeprecationWarning):
        assert load_config(old)["stage1"]["preset"] == "cpu-quick"


def test_a_score_sampler_integrates_the_objectives_own_sde():
    from flowkit_motion.method.stage2 import sampler_for

    # the sampler section names no sigma: the reverse SDE is the objective's
    cfg = load_config(
        "vesde",
        profile="tiny",
        overrides=[
            "stage2.objective.sigma_max=7.5",
            "stage2.sampler.name=euler",
            "stage2.sampler.name=ve_sde",
            "stage2.sampler.steps=5",
        ],
    )
    sampler, section = sampler_for(cfg)
    assert section == {"name": "ve_sde", "steps": 5}
    assert (sampler.sde.sigma_min, sampler.sde.sigma_max) == (0.01, 7.5)
    with pytest.raises(ValueError, match="sigma_max=3.0 contradicts"):
        sampler_for(cfg, {"sigma_max": 3.0})
