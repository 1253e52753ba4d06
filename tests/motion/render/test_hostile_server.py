"""``flowkit-motion serve`` against hostile and careless clients: a real server process on
127.0.0.1, real sockets, real signals, the real old-run fixture (no training needed).

The goal of the suite: a normal request answers in <= 2 s while 3 hostile requests and
200 stalled connections are open; foreign Host / Origin / Content-Type are 4xx.
"""

from __future__ import annotations

import http.client
import json
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
from pathlib import Path

import pytest
from viewer_support import CLI, ENV, start_server, stop_server

OLD_RUN = Path(__file__).resolve().parents[1] / "fixtures" / "run-0dda51c-tiny"
# the most one request may ask of a server started with --max-n 100 --max-steps 1000:
# 100 motions, 1000 Euler steps (8.5 s alone on a loaded 2-core machine)
HOSTILE = {"n": 100, "sampler": "euler", "steps": 1000}
# four times that, for the server started with --max-steps 4000 and a 2 s time limit: long
# enough to outlast the limit on an idle machine too (HOSTILE alone takes about 2 s there)
HEAVY = {"n": 100, "sampler": "euler", "steps": 4000}


def request(url: str, body, headers=None, method: str = "POST", path: str = "/api/sample", timeout: float = 60):
    """(status, parsed JSON or bytes, seconds) of one request on a fresh connection."""
    u = urllib.parse.urlparse(url)
    conn = http.client.HTTPConnection(u.hostname, u.port, timeout=timeout)
    data = body if isinstance(body, bytes) else (None if body is None else json.dumps(body).encode())
    h = {"Content-Type": "application/json"}
    h.update(headers or {})
    t0 = time.perf_counter()
    try:
        conn.request(method, path, body=data, headers=h)
        r = conn.getresponse()
        payload = r.read()
    finally:
        conn.close()
    seconds = time.perf_counter() - t0
    if r.getheader("Content-Type", "").startswith("application/json"):
        return r.status, json.loads(payload), seconds
    return r.status, payload, seconds


def stalled(url: str, k: int) -> list[socket.socket]:
    """``k`` connections that send headers and 10 of 100 body bytes, then nothing."""
    u = urllib.parse.urlparse(url)
    socks = []
    for _ in range(k):
        s = socket.create_connection((u.hostname, u.port), timeout=10)
        s.sendall(
            b"POST /api/sample HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
            b"Content-Length: 100\r\n\r\n" + b'{"n": 1, "'
        )
        socks.append(s)
    return socks


@pytest.fixture(scope="module")
def server():
    proc, url = start_server(OLD_RUN, "--max-n", "100", "--max-steps", "1000", "--time-limit", "30")
    yield proc, url
    if proc.poll() is None:
        stop_server(proc)


def test_foreign_host_origin_and_content_type_are_refused(server):
    _, url = server
    port = urllib.parse.urlparse(url).port
    for headers, status, needle in (
        ({"Host": "evil.example"}, 403, "Host"),
        ({"Host": f"evil.example:{port}"}, 403, "Host"),
        ({"Origin": "http://evil.example"}, 403, "Origin"),
        ({"Origin": "null"}, 403, "Origin"),
        ({"Origin": f"http://127.0.0.1:{port + 1}"}, 403, "Origin"),
        ({"Content-Type": "text/plain"}, 415, "Content-Type"),
        ({"Host": "evil.example", "Origin": "http://evil.example", "Content-Type": "text/plain"}, 403, "Host"),
    ):
        code, res, seconds = request(url, {"n": 1}, headers)
        assert code == status and needle in res["error"] and "\n" not in res["error"], (headers, res)
        assert seconds < 1.0  # refused before anything was sampled
    assert request(url, None, {"Host": "evil.example"}, method="GET", path="/")[0] == 403
    # this server's own page, and local names
    assert request(url, {"n": 1}, {"Origin": f"http://127.0.0.1:{port}"})[0] == 200
    assert request(url, {"n": 1}, {"Host": f"localhost:{port}"})[0] == 200


@pytest.mark.parametrize(
    "raw, needle",
    [
        (b'{"n": ' + b"9" * 5001 + b"}", "digits"),
        (json.dumps({"n": 1, "sampler": "euler", "options": {"shift": 1e-308}}).encode(), "options.shift"),
        (json.dumps({"n": 1, "sampler": "adaptive", "options": {"rtol": 1e-300}}).encode(), "options.rtol"),
        (json.dumps({"n": 100, "sampler": "adaptive", "options": {"rtol": 1e-7, "atol": 1e-7}}).encode(), "1e-05"),
        (b'{"n": 1e400}', "n: expected an integer"),
    ],
)
def test_every_input_error_is_400_with_one_line(server, raw, needle):
    _, url = server
    code, res, seconds = request(url, raw)
    assert code == 400 and needle in res["error"] and "\n" not in res["error"], res
    assert "sys." not in res["error"] and "internal" not in res["error"]
    assert seconds < 1.0


def test_a_normal_request_answers_within_2_s_beside_hostile_ones_and_stalled_connections(server):
    _, url = server
    socks = stalled(url, 200)
    results: list = []
    hostile = [threading.Thread(target=lambda: results.append(request(url, HOSTILE, timeout=120))) for _ in range(3)]
    for t in hostile:
        t.start()
    time.sleep(1.0)  # the three are sampling
    try:
        timings = []
        for seed in range(3):
            code, res, seconds = request(url, {"n": 1, "seed": seed}, timeout=30)
            assert code == 200, res
            timings.append(seconds)
        print(f"normal request beside 3 hostile + 200 stalled: {[round(t, 3) for t in timings]} s (loaded machine)")
        assert max(timings) <= 2.0, timings
    finally:
        for s in socks:
            s.close()
        for t in hostile:
            t.join(120)
    # the hostile ones were served too, in their turn, or stopped by the time limit (three
    # 8.5 s requests sharing a loaded machine can pass 30 s): never a 500 or a hang
    assert len(results) == 3
    for code, res, _ in results:
        assert code == 200 or (code == 503 and "time limit" in res["error"]), (code, res)


@pytest.fixture
def strict():
    proc, url = start_server(
        OLD_RUN,
        *("--max-n", "100", "--max-steps", "4000", "--max-pending", "1", "--time-limit", "2"),
        *("--timeout", "1", "--max-connections", "20"),
    )
    yield proc, url
    if proc.poll() is None:
        stop_server(proc)


def test_busy_time_limit_departed_client_stalled_body_and_connection_cap(strict, server):
    """Each bound is checked against what the same work does without it, measured in the
    same test, so the margins follow the machine's load instead of fixed seconds."""
    proc, url = strict
    # over the time limit: 503 after about 2 s. The control: a quarter of that work (HOSTILE,
    # 1000 of HEAVY's 4000 Euler steps), at the same time, on the server whose limit is 30 s
    control: list = []
    unbounded = threading.Thread(target=lambda: control.append(request(server[1], HOSTILE, timeout=120)))
    unbounded.start()
    code, res, seconds = request(url, HEAVY)
    assert code == 503 and "time limit" in res["error"] and seconds >= 2.0, (res, seconds)
    # busy: with one request sampling, the next one is 503 at once, before that one is done
    ended: list = []
    worker = threading.Thread(target=lambda: ended.append((request(url, HEAVY), time.perf_counter())))
    worker.start()
    time.sleep(0.5)
    code, res, _ = request(url, {"n": 1})
    refused_at = time.perf_counter()
    worker.join(60)
    assert code == 503 and "busy" in res["error"], res
    assert ended and refused_at < ended[0][1], "the busy request waited for the one sampling"
    # a client that leaves: its work is dropped, so the one slot is free again well before
    # the 2 s time limit would have freed it
    u = urllib.parse.urlparse(url)
    s = socket.create_connection((u.hostname, u.port))
    body = json.dumps({**HEAVY, "seed": 1}).encode()
    s.sendall(
        b"POST /api/sample HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
        + f"Content-Length: {len(body)}\r\n\r\n".encode()
        + body
    )
    sent = time.perf_counter()
    time.sleep(0.5)
    s.close()
    while True:
        code, res, _ = request(url, {"n": 1})
        if code == 200:
            break
        assert code == 503 and "busy" in res["error"], res
        assert time.perf_counter() - sent < 2.0, "the slot stayed taken until the time limit"
        time.sleep(0.05)
    # a body that stops at 10 of 100 bytes: the server closes the connection after its
    # --timeout of 1 s (the client would wait 10 s: recv raises then)
    (slow,) = stalled(url, 1)
    assert slow.recv(1024) == b""
    slow.close()
    # the connection cap: the 21st and later idle connections get 503 without a thread
    idle = [socket.create_connection((u.hostname, u.port), timeout=5) for _ in range(30)]
    time.sleep(0.3)
    refused = 0
    for c in idle[20:]:
        try:
            refused += c.recv(1024).startswith(b"HTTP/1.1 503")
        except OSError:
            pass
    for c in idle:
        c.close()
    assert refused == 10
    # once they are closed, the server answers again (until their threads have seen the
    # close, a new connection may still be over the cap: 503 and closed, a broken pipe here)
    end = time.monotonic() + 10
    code = None
    while code != 200 and time.monotonic() < end:
        try:
            code = request(url, {"n": 1})[0]
        except OSError:
            time.sleep(0.1)
    assert code == 200 and proc.poll() is None
    unbounded.join(120)
    (full_code, _, full_seconds) = control[0]
    print(f"time limit 2 s: answered in {seconds:.2f} s; a quarter of the work unbounded: {full_seconds:.2f} s")
    # without the limit the request would take four times the control (Euler steps cost alike)
    assert full_code in (200, 503) and seconds < (2.0 + 4 * full_seconds) / 2, (seconds, full_seconds)


def test_sigterm_while_sampling_exits_0(strict):
    proc, url = strict
    worker = threading.Thread(target=lambda: request(url, HEAVY, timeout=30))
    worker.start()
    time.sleep(0.8)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    worker.join(30)
    assert proc.returncode == 0, err[-2000:]
    assert "terminate called" not in err and "Traceback" not in err and "stopped" in err


def _status(pid: int) -> tuple[bool, bool]:
    """(SIGTERM has a handler, libtorch is loaded) in process ``pid``, from /proc."""
    try:
        fields = dict(line.split(":\t", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines())
        maps = Path(f"/proc/{pid}/maps").read_text()
    except (OSError, ValueError):
        return False, False
    return bool(int(fields["SigCgt"], 16) >> (signal.SIGTERM - 1) & 1), "libtorch" in maps


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="reads /proc to know how far start-up is")
@pytest.mark.parametrize("stage", ["before torch is imported", "while torch is loaded"])
def test_sigterm_during_start_up_exits_0(stage):
    proc = subprocess.Popen(
        [sys.executable, "-c", CLI, "serve", "--run", str(OLD_RUN), "--port", "0", "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    end = time.monotonic() + 60
    caught = torch = False
    while proc.poll() is None and time.monotonic() < end:
        caught, torch = _status(proc.pid)
        if torch if stage == "while torch is loaded" else caught:
            break
        time.sleep(0.001)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    # at that stage the handler was already there, and serving had not begun
    assert caught and torch == (stage == "while torch is loaded") and "serving" not in out, (stage, caught, torch, out)
    assert proc.returncode == 0 and "Traceback" not in err and "stopped" in err, (proc.returncode, err[-2000:])
