"""The viewer page and the served app in a real headless Chromium (Debian's, driven by playwright).

Checks what a person would: the canvases are drawn, the motion plays, the console stays
clean, Generate brings new motions, and every download link gives a BVH (or npz / zip)
that the project's own readers read back. Screenshots are kept in the test's tmp folder.
"""

from __future__ import annotations

import io
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest
from viewer_support import chromium, page_data, start_server, stop_server, tiny_run

from flowkit_motion.cli import main as cli_main
from flowkit_motion.data import get_skeleton, load_samples, read_bvh, write_bvh
from flowkit_motion.method.packed import load_pretrained
from flowkit_motion.render.viewer import decode_motion

pytestmark = pytest.mark.slow
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e '.[test]')")
SKEL = get_skeleton("bandai-namco-2")

# fraction of a tile's pixels that differ from the canvas background, and a checksum of the pixels
_CANVAS_STATE = """k => {
  const c = document.querySelectorAll('.tile canvas')[k];
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let other = 0, sum = 0;
  for (let i = 0; i < d.length; i += 4) {
    if (Math.abs(d[i] - 251) + Math.abs(d[i + 1] - 251) + Math.abs(d[i + 2] - 250) > 30) other++;
    sum = (sum * 31 + d[i] + 3 * d[i + 1] + 7 * d[i + 2]) % 1000000007;
  }
  return [other / (c.width * c.height), sum];
}"""


@pytest.fixture(scope="module")
def browser():
    path = chromium()
    if not path:
        pytest.skip("no Chromium found (apt-get install chromium; .ci/run installs it)")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=path, args=["--no-sandbox"])
        yield b
        b.close()


def _open(browser, url):
    page = browser.new_page(viewport={"width": 1400, "height": 900}, accept_downloads=True)
    errors = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    return page, errors


def _assert_drawn_and_playing(page, k=0):
    page.wait_for_function("window.flowkitViewer && window.flowkitViewer.tiles() > 0")
    page.wait_for_timeout(300)
    filled, first = page.evaluate(_CANVAS_STATE, k)
    assert filled > 0.005, f"tile {k} looks blank ({filled:.4f} of its pixels drawn)"
    f0 = page.evaluate("window.flowkitViewer.frame()")
    page.wait_for_timeout(500)
    _, second = page.evaluate(_CANVAS_STATE, k)
    assert page.evaluate("window.flowkitViewer.frame()") != f0, "the frame counter did not move"
    assert first != second, "two frames of tile 0 are the same picture: the motion does not play"


def _download(page, selector):
    with page.expect_download() as info:
        page.click(selector)
    d = info.value
    path = Path(d.path())
    return d.suggested_filename, path


def test_view_page_draws_plays_and_downloads_bvh_that_reads_back(browser, tmp_path_factory, shared_data, tmp_path):
    run = tiny_run(tmp_path_factory)
    gen = tmp_path / "gen.npz"
    assert cli_main(["sample", "--run", str(run), "--n", "4", "--out", str(gen), "--no-progress"]) == 0
    html = tmp_path / "page.html"
    assert cli_main(["view", str(gen), "--compare", "bandai-namco-2:test", "--n", "4", "--out", str(html)]) == 0
    data = page_data(html.read_text())
    page, errors = _open(browser, html.as_uri())
    assert page.evaluate("window.flowkitViewer.tiles()") == 8
    _assert_drawn_and_playing(page, 4)  # a real clip: it moves for certain
    page.screenshot(path=str(tmp_path / "view.png"))
    # each tile prints its plausibility figures and each group their means, as the page's data has them
    jerk = data["groups"][1]["motions"][0]["stats"]["jerk"]
    shown = page.evaluate("window.flowkitViewer.stats(4)")
    printed = float(re.search(r"· Jerk ([0-9.]+) m/s³", shown).group(1))
    assert shown.startswith("Skating ") and abs(printed - jerk) <= 0.0051 * max(jerk, 1.0)  # 3 figures
    groups = page.evaluate("window.flowkitViewer.groupStats()")
    assert len(groups) == 2 and all("Bone std" in g and "±" in g for g in groups)
    # controls: pause freezes the frame, the scrubber sets it, orbiting redraws the tile
    page.click("#play")
    frozen = page.evaluate("window.flowkitViewer.frame()")
    page.wait_for_timeout(300)
    assert page.evaluate("window.flowkitViewer.frame()") == frozen
    page.fill("#scrub", "0")
    page.dispatch_event("#scrub", "input")
    assert page.evaluate("window.flowkitViewer.frame()") == 0
    before = page.evaluate(_CANVAS_STATE, 4)[1]
    box = page.locator(".tile canvas").nth(4).bounding_box()
    page.mouse.move(box["x"] + 50, box["y"] + 50)
    page.mouse.down()
    page.mouse.move(box["x"] + 150, box["y"] + 80, steps=5)
    page.mouse.up()
    page.wait_for_timeout(100)
    assert page.evaluate(_CANVAS_STATE, 4)[1] != before, "dragging did not orbit the view"
    # each tile's BVH link: the project's reader reads it back, at the positions shown
    for group, index in [(0, 0), (1, 0)]:
        name, path = _download(page, f".tile >> nth={4 * group + index} >> a.bvh")
        assert name.endswith(".bvh")
        m = read_bvh(path)
        shown = decode_motion(data["groups"][group]["motions"][index], SKEL.num_joints)
        assert sorted(m.joint_names) == sorted(SKEL.joint_names) and m.fps == data["fps"]
        back = m.positions[:, [m.joint_names.index(n) for n in SKEL.joint_names]]  # file order is depth-first
        assert back.shape == shown.shape
        err = np.linalg.norm(back - shown, axis=-1)
        assert np.abs(back[:, 0] - shown[:, 0]).max() < 1e-5  # the root channel is exact
        if group == 1:  # real motion: rigid bones, so every joint comes back (quantisation of the page: 0.5 mm)
            assert err.max() < 0.005, err.max()
        else:  # generated: bones made rigid at their mean length
            bones = [np.linalg.norm(shown[:, j] - shown[:, p], axis=-1) for j, p in enumerate(SKEL.parents) if p >= 0]
            slack = sum(float(b.max() - b.min()) for b in bones)
            assert err.max() < 0.01 + slack, (err.max(), slack)
    assert not errors, errors


def test_bvh_of_a_skeleton_without_rest_offsets_reads_back(browser, shared_data, tmp_path):
    # the real HumanML3D sequence: 22 SMPL joints, no rest pose (frame 0 is used), joints not in depth-first order
    from flowkit_motion.data import load_dataset, save_samples

    clips = load_dataset("humanml3d", root=shared_data / "humanml3d-sample")
    x = clips.positions[0][:60]
    npz, html = tmp_path / "h.npz", tmp_path / "h.html"
    save_samples(npz, x[None], np.array([-1]), [], clips.skeleton, clips.fps)
    assert cli_main(["view", str(npz), "--out", str(html)]) == 0
    page, errors = _open(browser, html.as_uri())
    _assert_drawn_and_playing(page, 0)
    name, path = _download(page, ".tile >> nth=0 >> a.bvh")
    m = read_bvh(path)
    names = list(clips.skeleton.joint_names)
    back = m.positions[:, [m.joint_names.index(n) for n in names]]
    assert np.linalg.norm(back - x, axis=-1).max() < 0.005
    assert not errors, errors


def test_served_page_generates_and_downloads(browser, tmp_path_factory, shared_data, tmp_path):
    run = tiny_run(tmp_path_factory)
    proc, url = start_server(run)
    try:
        page, errors = _open(browser, url + "/")
        page.wait_for_function("window.flowkitViewer && window.flowkitViewer.tiles() > 0", timeout=60000)
        page.select_option("#label", "run")
        page.fill("#n", "6")
        page.select_option("#sampler", "euler")
        page.fill("#steps", "8")
        page.fill("#seed", "3")
        old = page.evaluate(_CANVAS_STATE, 0)[1]
        page.click("#generate")
        page.wait_for_function("document.querySelector('#status').textContent.includes('6 motions in')", timeout=60000)
        assert page.evaluate("window.flowkitViewer.tiles()") == 6
        assert "8 network evaluations" in page.text_content("#status")
        caps = page.locator(".tile .cap").all_text_contents()
        assert caps == ["run \u00b7 euler(steps=8)"] * 6
        # the generated motions print their plausibility figures, and the set its means
        assert page.evaluate("window.flowkitViewer.stats(0)").startswith("Skating ")
        assert "Jerk" in page.evaluate("window.flowkitViewer.groupStats()")[0]
        _assert_drawn_and_playing(page, 0)
        assert page.evaluate(_CANVAS_STATE, 0)[1] != old
        page.screenshot(path=str(tmp_path / "serve.png"))
        name, path = _download(page, ".tile >> nth=0 >> a.bvh")
        m = read_bvh(path)
        assert m.positions.shape == (60, 21, 3) and m.joint_names == list(SKEL.joint_names)
        name, path = _download(page, "#dl-npz")
        s = load_samples(path.rename(path.with_suffix(".npz")))
        assert name == "motions.npz" and s.positions.shape == (6, 60, 21, 3)
        assert [s.label_name(i) for i in range(6)] == ["run"] * 6
        assert np.abs(s.positions[0, :, 0] - m.positions[:, 0]).max() < 1e-4  # the tile's BVH is motion 0
        name, path = _download(page, "#dl-bvh")
        with zipfile.ZipFile(io.BytesIO(path.read_bytes())) as zf:
            assert len(zf.namelist()) == 6 and all(n.endswith("_run.bvh") for n in zf.namelist())
        # a refused request shows its one-line message and the page keeps working
        page.fill("#n", "100000")
        page.click("#generate")
        page.wait_for_function("document.querySelector('#status').className === 'error'")
        assert "n: expected" in page.text_content("#status")
        # the browser logs the refused request's 400 as a failed resource load; nothing else may appear
        assert all("400" in e for e in errors), errors
    finally:
        rc, err = stop_server(proc)
    assert rc == 0 and "Traceback" not in err


def test_view_page_draws_in_firefox_too(tmp_path):
    import shutil
    import subprocess

    from PIL import Image

    firefox = shutil.which("firefox") or shutil.which("firefox-esr")
    if not firefox:
        pytest.skip("no Firefox found (apt-get install firefox-esr)")
    html = tmp_path / "page.html"
    fix = Path(__file__).resolve().parents[1] / "fixtures" / "bandai-mini" / "data"
    assert cli_main(["view", *map(str, sorted(fix.glob("*.bvh"))[:2]), "--out", str(html)]) == 0
    shot = tmp_path / "firefox.png"
    subprocess.run(
        [firefox, "--headless", "--window-size=1200,700", "--screenshot", str(shot), html.as_uri()],
        capture_output=True,
        timeout=180,
        env={**__import__("os").environ, "HOME": str(tmp_path)},
    )
    rgb = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    # the script paints the canvases' background (#fbfbfa): without it they stay white
    canvas = np.abs(rgb - [251, 251, 250]).sum(-1) < 3
    assert canvas.sum() > 10000, "no canvas was painted"
    rows, cols = np.flatnonzero(canvas.any(1)), np.flatnonzero(canvas.any(0))
    inside = rgb[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]
    # and on them limbs in the left (blue) and right (red) colours
    blue = (np.abs(inside - [0x1F, 0x6F, 0xD1]).sum(-1) < 40).sum()
    red = (np.abs(inside - [0xD1, 0x34, 0x3A]).sum(-1) < 40).sum()
    assert blue > 200 and red > 200, (blue, red)


def test_served_page_builds_a_sequence_with_a_start_clip_and_plays_the_long_take(browser, tmp_path):
    # the shipped model behind the page: a 2-segment timeline after an uploaded BVH clip
    pipe = load_pretrained("bandai-namco-2", device="cpu")
    clip = write_bvh(tmp_path / "walk.bvh", pipe.sample(1, label="walk", seed=3).positions[0], pipe.skeleton, pipe.fps)
    proc, url = start_server(None, "--max-n", "4", pretrained="bandai-namco-2")
    try:
        page, errors = _open(browser, url + "/")
        page.wait_for_function("document.getElementById('status').textContent.indexOf('s each') >= 0", timeout=60000)
        page.fill("#n", "1")
        page.click("#add-segment")
        page.click("#add-segment")
        for k, (action, seconds) in enumerate([("walk", "2"), ("run", "3")]):
            row = page.locator(".segment").nth(k)
            row.locator(".seg-action").select_option(action)
            row.locator(".seg-seconds").fill(seconds)
        page.click("#add-segment")  # a third, removed again
        page.locator(".segment").nth(2).locator(".seg-remove").click()
        assert page.locator(".segment").count() == 2
        assert page.text_content("#timeline-total") == "total 5.0 s"
        page.set_input_files("#start-clip", str(clip))
        page.wait_for_function("document.getElementById('start-clip-name').textContent.indexOf('walk.bvh') >= 0")
        page.select_option("#speed", "2")
        page.click("#generate")
        page.wait_for_function(
            "document.getElementById('status').textContent.indexOf(', 5.0 s each') >= 0", timeout=60000
        )
        assert page.evaluate("window.flowkitViewer.tiles()") == 1
        assert page.evaluate("window.flowkitViewer.frames(0)") == 100  # 5 s at 20 fps
        # it plays past the model's one window (60 frames)
        page.wait_for_function("window.flowkitViewer.frame() > 70", timeout=15000)
        page.screenshot(path=str(tmp_path / "long.png"), full_page=True)
        # a bad clip is the server's one line, shown in the page
        bad = tmp_path / "bad.bvh"
        bad.write_text("HIERARCHY\nROOT Hips\n")
        page.set_input_files("#start-clip", str(bad))
        page.wait_for_function("document.getElementById('start-clip-name').textContent.indexOf('bad.bvh') >= 0")
        page.click("#generate")
        page.wait_for_function("document.getElementById('status').className === 'error'", timeout=30000)
        assert page.text_content("#status").startswith("start: ")
        assert not [e for e in errors if "400" not in e], errors
    finally:
        stop_server(proc)
