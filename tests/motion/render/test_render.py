"""Rendering: GIF frames/size, filmstrip PNG, pixels where the skeleton is, bad input."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from flowkit_motion.data import load_dataset
from flowkit_motion.render import project, render_filmstrip, render_gif, render_mp4

FIX = Path(__file__).resolve().parents[1] / "fixtures" / "bandai-mini"


@pytest.fixture(scope="module")
def windows():
    clips = load_dataset("bandai-namco-2", root=FIX, use_cache=False)
    x, y = clips.windows(20)
    return clips, x, y


def test_projection_is_orthographic_rotation():
    p = np.random.default_rng(0).normal(size=(50, 3))
    q = project(p, yaw_deg=0, pitch_deg=0)
    np.testing.assert_allclose(q, p[:, :2])
    # distances in the image never exceed 3D distances (orthographic projection)
    q = project(p, 35, 20)
    d3 = np.linalg.norm(p[:, None] - p[None], axis=-1)
    d2 = np.linalg.norm(q[:, None] - q[None], axis=-1)
    assert (d2 <= d3 + 1e-12).all()


def test_gif_grid_frames_and_content(windows, tmp_path):
    clips, x, y = windows
    out = render_gif(x[:4], clips.skeleton, tmp_path / "g.gif", titles=[clips.label_names[k] for k in y[:4]], fps=10)
    im = Image.open(out)
    assert im.n_frames == 20 and im.info["duration"] == 100
    frames = []
    for k in (0, 19):
        im.seek(k)
        frames.append(np.asarray(im.convert("RGB"), dtype=np.int16))
    # something moves between the first and the last frame, and frames are not blank
    assert np.abs(frames[0] - frames[1]).sum() > 0
    assert (frames[0].sum(-1) < 600).mean() > 0.001
    assert not list(tmp_path.glob(".g.*"))  # no temp file left


def test_single_motion_and_list_of_unequal_lengths(windows, tmp_path):
    clips, x, _ = windows
    render_gif(x[0], clips.skeleton, tmp_path / "one.gif")
    out = render_gif([clips.positions[0][:8], clips.positions[1][:12]], "bandai-namco-2", tmp_path / "two.gif")
    assert Image.open(out).n_frames == 12


def test_filmstrip_png(windows, tmp_path):
    clips, x, y = windows
    out = render_filmstrip(x[:2], clips.skeleton, tmp_path / "s.png", titles=["a", "b"], frames=4)
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape[0] < img.shape[1]  # 2 rows x 4 columns
    assert (np.abs(img.astype(int) - 255).sum(-1) > 100).mean() > 0.002  # coloured bones present


def test_bad_input(windows, tmp_path):
    clips, x, _ = windows
    with pytest.raises(ValueError, match="joints"):
        render_gif(x[:, :, :5], clips.skeleton, tmp_path / "a.gif")
    with pytest.raises(ValueError, match="titles"):
        render_gif(x[:2], clips.skeleton, tmp_path / "a.gif", titles=["only one"])
    with pytest.raises(ValueError, match="out"):
        render_gif(x[:2], clips.skeleton, tmp_path / "a.png")
    bad = x[:1].copy()
    bad[0, 3, 2, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        render_gif(bad, clips.skeleton, tmp_path / "a.gif")
    if shutil.which("ffmpeg") is None and importlib.util.find_spec("imageio_ffmpeg") is None:
        with pytest.raises(FileNotFoundError, match="ffmpeg"):
            render_mp4(x[:1], clips.skeleton, tmp_path / "a.mp4")
    else:
        assert render_mp4(x[:1], clips.skeleton, tmp_path / "a.mp4").stat().st_size > 0
    assert not list(tmp_path.iterdir()) or all(p.suffix == ".mp4" for p in tmp_path.iterdir())
