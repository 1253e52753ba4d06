"""Sample file format and the data / render / export-bvh commands (run in-process)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flowkit_motion.cli import main
from flowkit_motion.data import load_dataset, load_samples, read_bvh, save_samples

FIX = Path(__file__).resolve().parents[1] / "fixtures" / "bandai-mini"


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("FLOWKIT_CACHE", str(tmp_path / "cache"))


@pytest.fixture()
def samples(tmp_path, cache):
    clips = load_dataset("bandai-namco-2", root=FIX)
    x, y = clips.windows(30)
    y = y.copy()
    y[-1] = -1
    path = save_samples(tmp_path / "s.npz", x, y, clips.label_names, "bandai-namco-2", 20)
    return path, x, y, clips


def test_samples_round_trip(samples):
    path, x, y, clips = samples
    s = load_samples(path)
    np.testing.assert_array_equal(s.positions, x)
    np.testing.assert_array_equal(s.labels, y)
    assert s.label_names == clips.label_names and s.skeleton.name == "bandai-namco-2" and s.fps == 20.0
    assert s.label_name(len(s) - 1) == "" and s.label_name(0) == clips.label_names[y[0]]


def test_samples_accept_torch_and_validate(tmp_path):
    import torch

    x = torch.zeros(2, 5, 21, 3)
    p = save_samples(tmp_path / "t.npz", x, torch.tensor([0, -1]), ["a"], "bandai-namco-2", 20)
    assert load_samples(p).positions.dtype == np.float32
    with pytest.raises(ValueError, match="positions"):
        save_samples(tmp_path / "b.npz", np.zeros((2, 5, 20, 3)), [0, 0], ["a"], "bandai-namco-2", 20)
    with pytest.raises(ValueError, match="labels"):
        save_samples(tmp_path / "b.npz", np.zeros((2, 5, 21, 3)), [0, 3], ["a"], "bandai-namco-2", 20)
    with pytest.raises(ValueError, match="skeleton"):
        save_samples(tmp_path / "b.npz", np.zeros((2, 5, 21, 3)), [0, 0], ["a"], "nope", 20)
    assert not (tmp_path / "b.npz").exists()


def test_load_samples_errors_name_file_and_field(tmp_path):
    p = tmp_path / "bad.npz"
    np.savez(p, positions=np.zeros((1, 2, 21, 3), np.float32), labels=np.zeros(1, np.int64))
    with pytest.raises(ValueError, match=r"bad.npz: missing field\(s\) label_names"):
        load_samples(p)
    np.savez(
        p,
        positions=np.zeros((1, 2, 21, 3), np.float32),
        labels=np.zeros(2, np.int64),
        label_names=np.array(["a"]),
        skeleton=np.array("bandai-namco-2"),
        fps=np.array(20.0),
        format_version=np.array(1),
    )
    with pytest.raises(ValueError, match="bad.npz: labels"):
        load_samples(p)
    p.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="bad.npz"):
        load_samples(p)


def test_data_info_folder_and_sample_file(samples, capsys):
    path, x, y, clips = samples
    assert main(["data", "info", str(FIX), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["clips"] == 5 and info["joints"] == 21 and info["fps"] == 20.0
    assert sum(info["class_counts"].values()) == 5 and info["class_counts"]["run"] == 1
    assert info["source_frames"] == sum(int(read_bvh(f).num_frames) for f in (FIX / "data").glob("*.bvh"))
    assert info["splits"]["train"] + info["splits"]["test"] == 5
    assert main(["data", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "5 clips x 30 frames" in out and "(none)" in out


def test_data_info_unknown_target(capsys):
    assert main(["data", "info", "no-such-thing"]) == 2
    assert "no-such-thing" in capsys.readouterr().err


def test_render_and_export_bvh_commands(samples, tmp_path, capsys):
    path, x, y, clips = samples
    assert main(["render", str(path), "--out", str(tmp_path / "r.gif"), "--max", "2"]) == 0
    assert (tmp_path / "r.gif").stat().st_size > 0
    assert main(["render", str(path), "--out", str(tmp_path / "r.png"), "--max", "2", "--frames", "3"]) == 0
    assert main(["export-bvh", str(path), "--out", str(tmp_path / "bvh")]) == 0
    files = sorted((tmp_path / "bvh").glob("*.bvh"))
    assert len(files) == len(x) and files[-1].name.endswith("_none.bvh")
    for i, f in enumerate(files):
        back = read_bvh(f)
        assert back.fps == 20.0
        np.testing.assert_allclose(back.positions, x[i], atol=1e-3)
    # a BVH can be rendered directly too (ours, and an original with its constant joint_Root)
    assert main(["render", str(files[0]), "--out", str(tmp_path / "b.gif")]) == 0
    from flowkit_motion.render.files import load_for_render

    orig = sorted((FIX / "data").glob("*.bvh"))[0]
    motions, skel, _, fps = load_for_render(orig)
    assert skel.name == "bandai-namco-2" and motions[0].shape[1] == 21 and fps == 30.0
    assert main(["render", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "x.gif")]) == 2
