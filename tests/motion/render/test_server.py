"""``flowkit-motion serve`` as a real subprocess on 127.0.0.1: the JSON API, bad requests, concurrency, Ctrl-C."""

from __future__ import annotations

import http.client
import io
import json
import urllib.parse
import urllib.request
import zipfile
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from viewer_support import page_data, post, start_server, stop_server, tiny_run

import flowkit_motion
from flowkit_motion.cli import main as cli_main
from flowkit_motion.data import get_skeleton, read_bvh
from flowkit_motion.eval import measure_plausibility

MAX_N = 32


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, shared_data):
    return tiny_run(tmp_path_factory)


@pytest.fixture(scope="module")
def pipe(run_dir):
    return flowkit_motion.load(run_dir, device="cpu")


@pytest.fixture(scope="module")
def server(run_dir):
    proc, url = start_server(run_dir, "--max-n", str(MAX_N), "--max-steps", "50")
    yield proc, url
    if proc.poll() is None:
        stop_server(proc)


def _get(url):
    try:
        with urllib.request.urlopen(url, timeout=30) as r:
            return r.status, r.read(), dict(r.headers)
    except urllib.error.HTTPError as e:
        return e.code, e.read(), dict(e.headers)


def test_info_describes_the_run(server, pipe):
    _, url = server
    status, body, _ = _get(url + "/api/info")
    info = json.loads(body)
    assert status == 200 and info["labels"] == pipe.label_names and info["conditional"] is True
    # an action-only run trained with condition dropout (the configs' default): guidance, no styles
    assert pipe.config["stage2"]["cond_dropout"] > 0
    assert info["styles"] is None and info["supports_guidance"] is True
    names = [s["name"] for s in info["samplers"]]
    assert names[0] == pipe.config["stage2"]["sampler"]["name"] and "euler" in names
    assert "vp_sde" not in names and "ve_sde" not in names  # score samplers cannot run a velocity model
    euler = next(s for s in info["samplers"] if s["name"] == "euler")
    assert euler["options"]["steps"] == {"type": "int", "default": 10, "min": 1, "max": 50}
    skel = get_skeleton("bandai-namco-2")
    assert info["skeleton"]["joints"] == list(skel.joint_names) and info["skeleton"]["parents"] == list(skel.parents)
    assert info["fps"] == pipe.fps and info["frames"] == pipe.window and info["max_n"] == MAX_N
    status, html, headers = _get(url + "/")
    assert status == 200 and headers["Content-Type"].startswith("text/html")
    assert page_data(html.decode())["live"] == {"api": "api"}


def test_sample_equals_the_pipeline_and_downloads_hold_the_same_motions(server, pipe):
    _, url = server
    body = {"n": 4, "label": "walk", "sampler": "euler", "steps": 3, "seed": 7}
    status, res, _ = post(url + "/api/sample", body)
    assert status == 200, res
    pos = np.asarray(res["positions"])
    ref = pipe.sample(4, label="walk", sampler={"name": "euler", "steps": 3}, seed=7)
    assert pos.shape == (4, pipe.window, 21, 3) and np.abs(pos - ref.positions).max() < 1e-5
    assert res["labels"] == ["walk"] * 4 and res["nfe"] == 3 and res["seed"] == 7
    assert res["sampler"] == "euler(steps=3)" and res["styles"] is None
    jerk = measure_plausibility(ref.positions, ref.skeleton, ref.fps).jerk  # each motion's figures come along
    np.testing.assert_allclose([m["jerk"] for m in res["stats"]], jerk, rtol=1e-6)
    assert res["group_stats"]["jerk"]["n"] == 4
    status, npz, headers = post(url + "/api/sample.npz", body)
    assert status == 200 and "motions.npz" in headers["Content-Disposition"]
    with np.load(io.BytesIO(npz)) as z:
        assert np.abs(z["positions"] - pos).max() < 1e-5 and list(z["labels"]) == [pipe.label_names.index("walk")] * 4
    status, zbytes, _ = post(url + "/api/sample.bvh.zip", body)
    assert status == 200
    with zipfile.ZipFile(io.BytesIO(zbytes)) as zf, __import__("tempfile").TemporaryDirectory() as tmp:
        names = sorted(zf.namelist())
        assert names == [f"{i:04d}_walk.bvh" for i in range(4)]
        zf.extractall(tmp)
        for i, name in enumerate(names):
            m = read_bvh(f"{tmp}/{name}")
            assert m.positions.shape == (pipe.window, 21, 3) and m.joint_names == list(
                get_skeleton("bandai-namco-2").joint_names
            )
            # rigid bones at the clip's mean lengths: the root follows exactly, joints stay near
            assert np.abs(m.positions[:, 0] - pos[i, :, 0]).max() < 1e-4


BAD = [
    ({"n": 2, "label": "fly"}, "unknown action 'fly'"),
    ({"n": 0}, "n: expected 1 <= n <= 32"),
    ({"n": MAX_N + 1}, "n: expected 1 <= n <= 32"),
    ({"n": -3}, "n: expected"),
    ({"n": "4"}, "n: expected an integer"),
    ({"n": True}, "n: expected an integer"),
    ({"n": 2.5}, "n: expected an integer"),
    ({}, "n: missing"),
    ({"n": 2, "sampler": "euler", "steps": 0}, "steps: expected 1 <= steps <= 50"),
    ({"n": 2, "sampler": "euler", "steps": 51}, "steps: expected 1 <= steps <= 50"),
    ({"n": 2, "sampler": "euler", "steps": "10"}, "steps: expected an integer"),
    ({"n": 2, "sampler": "euler", "eta": 0.5}, "sampler 'euler' has no option 'eta'"),
    ({"n": 2, "sampler": "divsde", "eta": -1}, "eta: expected 0 <= eta <= 10"),
    ({"n": 2, "sampler": "divsde", "eta": "high"}, "eta: expected a number"),
    ({"n": 2, "sampler": "vp_sde"}, "sampler: unknown or incompatible sampler"),
    ({"n": 2, "sampler": 3}, "sampler: unknown or incompatible sampler"),
    ({"n": 2, "label": 3.5}, "label: expected an action name"),
    ({"n": 2, "label": 99}, "label: expected 0 <= label <= 9"),
    ({"n": 2, "style": "elderly"}, "this run has no styles"),
    ({"n": 2, "guidance": -1.0}, "guidance: expected 0 <="),
    ({"n": 2, "seed": -1}, "seed: expected 0 <="),
    ({"n": 2, "seed": "zero"}, "seed: expected an integer"),
    ({"n": 2, "speed": 1}, "unknown key(s) speed"),
    ({"n": 2, "sampler": "adaptive", "options": {"rtol": "tight"}}, "options.rtol: expected float"),
    ({"n": 2, "sampler": "euler", "options": {"bogus": 1}}, "has no option 'bogus'"),
    ([1, 2], "expected a JSON object"),
]


@pytest.mark.parametrize("body,message", BAD, ids=[m for _, m in BAD])
def test_bad_request_is_400_with_one_line(server, body, message):
    _, url = server
    status, res, _ = post(url + "/api/sample", body)
    assert status == 400 and message in res["error"] and "\n" not in res["error"], res


def test_malformed_oversized_and_bodiless_requests_then_the_server_still_serves(server):
    proc, url = server
    for raw, message in (
        (b'{"n": 2', "not valid JSON"),
        (b"\xff\xfe", "not valid JSON"),
        (b'{"n": ' + b" " * 20000 + b"2}", "over the limit"),
    ):
        status, res, _ = post(url + "/api/sample", raw, raw=True)
        assert status == 400 and message in res["error"] and "\n" not in res["error"]
    host = urllib.parse.urlparse(url)
    conn = http.client.HTTPConnection(host.hostname, host.port, timeout=30)
    conn.putrequest("POST", "/api/sample")
    conn.putheader("Content-Type", "application/json")
    conn.endheaders()  # no Content-Length, no body
    r = conn.getresponse()
    assert r.status == 400 and "Content-Length" in json.loads(r.read())["error"]
    conn.close()
    assert _get(url + "/api/sample")[0] == 405 and _get(url + "/nothing")[0] == 404
    assert _get(url + "/api/info")[0] == 200 and proc.poll() is None


def test_twenty_concurrent_requests_each_get_their_own_motions(server, pipe):
    _, url = server
    bodies = [
        {"n": 2, "label": pipe.label_names[k % 10], "sampler": "euler", "steps": 2 + k % 3, "seed": k}
        for k in range(20)
    ]
    with ThreadPoolExecutor(max_workers=20) as pool:
        results = list(pool.map(lambda b: post(url + "/api/sample", b), bodies))
    for b, (status, res, _) in zip(bodies, results):
        assert status == 200, res
        ref = pipe.sample(2, label=b["label"], sampler={"name": "euler", "steps": b["steps"]}, seed=b["seed"])
        assert np.abs(np.asarray(res["positions"]) - ref.positions).max() < 1e-5, b
        assert res["labels"] == [b["label"]] * 2 and res["nfe"] == b["steps"]


def test_styles_and_guidance_are_offered_and_checked_when_the_pipeline_has_them(run_dir):
    from flowkit_motion.render.requests import BadRequest
    from flowkit_motion.render.server import ViewerApp

    pipe = flowkit_motion.load(run_dir, device="cpu")
    plain = ViewerApp(pipe)
    assert plain.styles is None and plain.supports_guidance is True  # action-only, trained with condition dropout
    pipe.supports_guidance = False  # what a run trained without dropout reports
    assert ViewerApp(pipe).info()["default_guidance"] is None
    # a pipeline trained with styles and condition dropout names them (the attributes of its contract)
    pipe.styles, pipe.supports_guidance = ["elderly", "youthful"], True
    app = ViewerApp(pipe, max_n=8)
    info = app.info()
    assert info["styles"] == ["elderly", "youthful"] and info["supports_guidance"] and info["default_guidance"] == 1.0
    req = app.parse(json.dumps({"n": 2, "style": "elderly", "guidance": 2.5}).encode())
    assert req["style"] == "elderly" and req["guidance"] == 2.5
    for body, message in (
        ({"n": 2, "style": "angry"}, "unknown style"),
        ({"n": 2, "guidance": 99}, "guidance: expected"),
        ({"n": 2, "guidance": float("nan")}, "guidance: expected a number"),
    ):
        with pytest.raises(BadRequest, match=message):
            app.parse(json.dumps(body).encode())


def test_unknown_pretrained_name_is_a_one_line_error(capsys):
    assert cli_main(["serve", "--pretrained", "dsdfm-bandai"]) == 2
    err = capsys.readouterr().err.strip()
    assert "dsdfm-bandai" in err and "bandai-namco-2" in err and len(err.splitlines()) == 1


def test_ctrl_c_stops_cleanly(server):
    proc, url = server
    rc, err = stop_server(proc)
    assert rc == 0 and "Traceback" not in err and "stopped" in err
