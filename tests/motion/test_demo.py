"""``flowkit-motion demo --quick``: the whole demo path (train, sample, render, BVH) on real data."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flowkit_motion.cli import main as cli_main


@pytest.mark.slow
def test_demo_quick_writes_every_artifact(shared_data, tmp_path, capsys):
    from flowkit_motion.data import load_samples, read_bvh

    out = tmp_path / "demo"
    code = cli_main(["demo", "--quick", "--out", str(out), "--no-progress"])
    printed = capsys.readouterr().out
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"] and summary["profile"] == "tiny"
    samples = load_samples(out / "samples.npz")
    names = samples.label_names
    assert len(names) == 10 and np.bincount(samples.labels, minlength=10).tolist() == [2] * 10
    assert samples.positions.shape[1:] == (60, 21, 3)
    # the config's action+style conditioning: every sample carries a style
    assert len(samples.style_names) == 7 and (samples.styles >= 0).all()
    # one BVH per action, readable, 60 frames
    assert len(summary["bvh"]) == 10
    assert read_bvh(summary["bvh"][0]).positions.shape[0] == 60
    gif = out / "samples.gif"
    assert gif.is_file() and gif.read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    # everything the user needs is printed
    for path in (str(out / "samples.npz"), "summary.json", "BVH", "GIF"):
        assert path in printed
    # a second run into the same folder is refused rather than silently replaced
    assert cli_main(["demo", "--quick", "--out", str(out), "--no-progress", "--no-eval"]) == 2
    assert "--overwrite" in capsys.readouterr().err


def test_demo_rejects_bad_arguments(tmp_path, capsys):
    code = cli_main(["demo", "--quick", "--out", str(tmp_path / "d"), "--set", "stage2.samplr.eta=1"])
    assert code == 2 and "unknown config key 'stage2.samplr.eta'" in capsys.readouterr().err
    code = cli_main(["demo", "--quick", "--out", str(tmp_path / "d"), "--n-per-action", "0"])
    assert code == 2 and "--n-per-action must be >= 1" in capsys.readouterr().err


def test_demo_condition_follows_the_config_unless_given():
    import tomllib

    from flowkit_motion.cli import build_parser
    from flowkit_motion.demo import demo_config
    from flowkit_motion.method.config import config_path

    args = build_parser().parse_args(["demo"])
    with open(config_path(args.config), "rb") as fh:
        written = tomllib.load(fh)["data"]["cond"]  # the config file itself, not its resolver
    cfg, profile = demo_config(args.config, cond=args.cond)
    assert profile == "demo" and cfg["data"]["cond"] == written == "action+style"
    for given in ("action", "style"):
        args = build_parser().parse_args(["demo", "--cond", given])
        assert demo_config(args.config, cond=args.cond)[0]["data"]["cond"] == given
