"""``flowkit-motion view`` / ``plot`` and the page builder: real clips in, the same motions in the page."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from viewer_support import page_data, tiny_run

from flowkit_motion.cli import main as cli_main
from flowkit_motion.data import (
    get_skeleton,
    load_dataset,
    load_samples,
    read_bvh,
    save_samples,
    skeleton_from_hierarchy,
)
from flowkit_motion.eval import measure_plausibility
from flowkit_motion.render.viewer import (
    SCRIPTS,
    STATIC,
    Group,
    decode_motion,
    encode_motion,
    joint_sides,
    page_html,
)

FIX = Path(__file__).resolve().parents[1] / "fixtures" / "bandai-mini"
SKEL = get_skeleton("bandai-namco-2")


@pytest.fixture(scope="module")
def clips():
    return load_dataset("bandai-namco-2", root=FIX, use_cache=False)


@pytest.fixture(scope="module")
def sample_file(clips, tmp_path_factory):
    x, y = clips.windows(60)
    path = tmp_path_factory.mktemp("samples") / "real.npz"
    save_samples(path, x, y, clips.label_names, clips.skeleton, clips.fps)
    return path, x, y


def _decoded(data, group=0):
    J = len(data["skeleton"]["joints"])
    return [decode_motion(m, J) for m in data["groups"][group]["motions"]]


def test_quantised_motions_come_back_within_half_a_millimetre(clips):
    for m in clips.positions:
        back = decode_motion(encode_motion(m), SKEL.num_joints)
        assert back.shape == m.shape and np.abs(back - m).max() <= 0.0005 + 1e-9
    far = np.stack([np.linspace(0, 200, 50)] * 3, axis=-1)[:, None, :]  # a 200 m walk: coarser steps
    rec = encode_motion(far)
    assert rec["step"] > 0.001 and np.abs(decode_motion(rec, 1) - far).max() <= rec["step"] / 2 + 1e-9
    with pytest.raises(ValueError, match="NaN"):
        encode_motion(np.full((2, 1, 3), np.nan))


def test_hundred_motions_fit_in_five_megabytes_with_no_network_reference():
    x = np.random.default_rng(0).normal(scale=0.5, size=(100, 60, 21, 3)).astype(np.float32)
    html = page_html([Group("", x)], SKEL, fps=20)
    assert len(html.encode()) <= 5 * 1024 * 1024
    assert not re.search(r"https?://|//cdn|@import|<link[^>]+href=\"(?!data:)", html)
    assert not re.search(r"""(src|href)=["'](?!data:|#)""", html.replace('href="#"', ""))
    data = page_data(html)
    assert len(data["groups"][0]["motions"]) == 100


def test_page_inlines_every_script_of_static_in_load_order():
    # a script left out of SCRIPTS would be shipped but never run (its global undefined)
    assert sorted(SCRIPTS) == sorted(p.name for p in STATIC.glob("*.js"))
    assert SCRIPTS[-1] == "viewer.js"  # it starts the page, so everything it calls must exist
    html = page_html([Group("", np.zeros((1, 2, 21, 3), np.float32))], SKEL, fps=20)
    at = [html.index((STATIC / name).read_text(encoding="utf-8")) for name in SCRIPTS]
    assert at == sorted(at)
    for name in SCRIPTS[:-1]:
        defined = re.search(r"^var (flowkit\w+) = ", (STATIC / name).read_text(encoding="utf-8"), re.M).group(1)
        later = "".join((STATIC / n).read_text(encoding="utf-8") for n in SCRIPTS[SCRIPTS.index(name) + 1 :])
        assert defined + "." in later, f"{name}: {defined} is used by no later script"
        earlier = "".join((STATIC / n).read_text(encoding="utf-8") for n in SCRIPTS[: SCRIPTS.index(name)])
        assert defined + "." not in earlier.replace("var " + defined, ""), f"{name}: {defined} used before it loads"


def test_left_and_right_joints_are_told_apart_for_every_known_skeleton():
    bandai = joint_sides(SKEL.joint_names)
    assert [n for n, s in zip(SKEL.joint_names, bandai) if s == "L"] == [
        n for n in SKEL.joint_names if n.endswith("_L")
    ]
    assert [n for n, s in zip(SKEL.joint_names, bandai) if s == "R"] == [
        n for n in SKEL.joint_names if n.endswith("_R")
    ]
    smpl = get_skeleton("smpl-24")
    sides = joint_sides(smpl.joint_names)
    assert all(
        (s == "L") == n.startswith("left") and (s == "R") == n.startswith("right")
        for n, s in zip(smpl.joint_names, sides)
    )


def test_view_sample_file_with_compare_keeps_positions_and_captions(sample_file, tmp_path, capsys):
    path, x, y = sample_file
    out = tmp_path / "page.html"
    assert (
        cli_main(
            ["view", str(path), "--compare", str(FIX / "data" / "dataset-2_run_active_048.bvh"), "--out", str(out)]
        )
        == 0
    )
    assert "wrote" in capsys.readouterr().out
    data = page_data(out.read_text())
    assert [g["name"].split(":")[0] for g in data["groups"]] == ["generated", "real"]
    gen = _decoded(data, 0)
    assert len(gen) == len(x) and max(np.abs(a - b).max() for a, b in zip(gen, x)) <= 0.0005 + 1e-6
    labels = [m["caption"]["label"] for m in data["groups"][0]["motions"]]
    assert labels == [load_samples(path).label_name(i) for i in range(len(x))]
    # the BVH (30 fps) is shown at the sample file's 20 fps: frame k is source time k / 20 s
    bvh = read_bvh(FIX / "data" / "dataset-2_run_active_048.bvh")
    real = bvh.positions[:, 1:]  # the constant joint_Root dropped
    shown = _decoded(data, 1)[0]
    assert data["fps"] == 20 and bvh.fps == 30
    assert len(shown) == (len(real) - 1) * 2 // 3 + 1
    assert np.abs(shown[::2] - real[::3][: len(shown[::2])]).max() <= 0.0005 + 1e-6


def test_each_motion_and_group_carries_its_plausibility_figures(sample_file, tmp_path, capsys):
    path, x, y = sample_file
    shaken = x + np.random.default_rng(0).normal(0, 0.01, x.shape).astype(np.float32)
    html = page_html([Group("real", list(x)), Group("shaken", list(shaken))], SKEL, fps=20)
    data = page_data(html)
    assert list(data["stat_titles"]) == ["skating", "jerk", "root_jerk", "bone_std", "bone_deviation"]
    ref = measure_plausibility(shaken, SKEL, 20.0)
    got = [m["stats"] for m in data["groups"][1]["motions"]]
    np.testing.assert_allclose([g["jerk"] for g in got], ref.jerk, rtol=1e-9)  # before quantisation
    real, shaken_set = data["groups"][0]["stats"], data["groups"][1]["stats"]
    assert real["bone_std"]["mean"] < 0.01 and shaken_set["bone_std"]["mean"] > 5
    assert shaken_set["jerk"]["mean"] > 3 * real["jerk"]["mean"] and shaken_set["jerk"]["n"] == len(x)
    assert (
        "stats" not in page_data(page_html([Group("", list(x))], SKEL, fps=20, stats=False))["groups"][0]["motions"][0]
    )
    # a BVH skeleton whose feet are not named still gets a page, without the figures
    anon = skeleton_from_hierarchy([f"j{k}" for k in range(SKEL.num_joints)], list(SKEL.parents))
    assert page_data(page_html([Group("", list(x))], anon, fps=20))["groups"][0]["stats"] is None
    out = tmp_path / "p.html"
    assert cli_main(["view", str(path), "--feet", "Heel", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--feet: " in err and "'Heel'" in err and not out.exists()
    assert cli_main(["view", str(path), "--feet", "Foot_L,Foot_R", "--out", str(out)]) == 0 and out.exists()


def test_view_several_bvh_files_shows_each_at_its_positions(tmp_path):
    files = sorted((FIX / "data").glob("*.bvh"))[:3]
    out = tmp_path / "bvh.html"
    assert cli_main(["view", *map(str, files), "--out", str(out)]) == 0
    data = page_data(out.read_text())
    assert [m["caption"]["label"] for m in data["groups"][0]["motions"]] == [f.stem for f in files]
    for f, shown in zip(files, _decoded(data)):
        assert np.abs(shown - read_bvh(f).positions[:, 1:]).max() <= 0.0005 + 1e-6
    assert cli_main(["view", str(files[0]), str(FIX / "README.md"), "--out", str(out)]) == 2


def test_view_dataset_split_filters_by_label_and_captions_style(shared_data, tmp_path):
    out = tmp_path / "test.html"
    assert cli_main(["view", "bandai-namco-2:test", "--n", "5", "--label", "walk", "--out", str(out)]) == 0
    data = page_data(out.read_text())
    motions = data["groups"][0]["motions"]
    assert len(motions) == 5 and {m["caption"]["label"] for m in motions} == {"walk"}
    test = load_dataset("bandai-namco-2", split="test")
    for m, back in zip(motions, _decoded(data)):
        i = m["caption"]["index"]
        assert test.label_names[test.labels[i]] == "walk"
        assert m["caption"]["style"] == test.style_names[test.styles[i]]
        assert np.abs(back - test.positions[i]).max() <= 0.0005 + 1e-6


def test_view_and_plot_a_trained_run(tmp_path_factory, shared_data, tmp_path):
    run = tiny_run(tmp_path_factory)
    for stage in ("stage1", "stage2"):
        assert (run / stage / "metrics.csv").read_text().startswith("step,")
    out = tmp_path / "run.html"
    assert cli_main(["view", str(run), "--n", "3", "--label", "run", "--out", str(out)]) == 0
    data = page_data(out.read_text())
    caps = [m["caption"] for m in data["groups"][0]["motions"]]
    assert [c["label"] for c in caps] == ["run"] * 3 and all(c["sampler"].startswith("divsde") for c in caps)
    assert data["plots"] and data["plots"][0]["src"].startswith("data:image/png;base64,")
    png = tmp_path / "curves.png"
    assert cli_main(["plot", str(run), "--out", str(png)]) == 0
    im = Image.open(png)
    assert im.size[0] >= 600 and im.size[1] >= 400
    pixels = np.asarray(im.convert("L"))
    assert (pixels < 128).mean() > 0.01  # axes, text and curves drawn


def test_bad_input_is_one_line_exit_2_and_nothing_written(sample_file, tmp_path, capsys):
    path, _, _ = sample_file
    cases = [
        (["view", str(path), "--out", str(tmp_path / "page.txt")], "--out"),
        (["view", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "a.html")], "missing.npz"),
        (["view", str(path), "--label", "fly", "--out", str(tmp_path / "a.html")], "fly"),
        (["view", str(path), "--n", "0", "--out", str(tmp_path / "a.html")], "--n"),
        (["view", "nosuchset:test", "--out", str(tmp_path / "a.html")], "nosuchset"),
        (["plot", str(tmp_path), "--out", str(tmp_path / "c.png")], "no training metrics"),
    ]
    for argv, word in cases:
        assert cli_main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert word in err and len(err.splitlines()) == 1 and "Traceback" not in err, (argv, err)
    assert not list(tmp_path.iterdir())


def test_render_mp4_uses_the_wheel_ffmpeg_without_a_system_one(sample_file, tmp_path, monkeypatch):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg", reason="the mp4 extra is not installed")
    path, x, _ = sample_file
    monkeypatch.setenv("PATH", str(tmp_path))  # no ffmpeg on PATH, as on a fresh machine
    assert cli_main(["render", str(path), "--max", "2", "--format", "mp4", "--out", str(tmp_path / "grid")]) == 0
    frames, seconds = imageio_ffmpeg.count_frames_and_secs(str(tmp_path / "grid.mp4"))
    assert frames == x.shape[1] and seconds == pytest.approx(x.shape[1] / 20, abs=0.1)


def test_render_mp4_without_any_ffmpeg_names_the_extra(sample_file, tmp_path, monkeypatch, capsys):
    import sys

    path, _, _ = sample_file
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # the extra is not installed: import fails
    assert cli_main(["render", str(path), "--out", str(tmp_path / "a.mp4")]) == 2
    err = capsys.readouterr().err.strip()
    assert "flowkit[mp4]" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "a.mp4").exists()
