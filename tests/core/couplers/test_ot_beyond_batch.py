"""OT over more than one step's batch: the global batch of 2 real gloo processes, and a
pool of k batches, each against a single-process exact_ot solve of the same points."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap

import pytest
import torch

import flowkit
from flowkit.couplers.beyond_batch import OTPool, pair_global

RANK_SCRIPT = textwrap.dedent(
    """
    import sys, torch, torch.distributed as dist
    import flowkit

    rank, port, out, sizes = int(sys.argv[1]), sys.argv[2], sys.argv[3], [int(s) for s in sys.argv[4].split(",")]
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=2)
    g = torch.Generator().manual_seed(rank)  # each rank draws its own share
    n, d = sizes[rank], 24
    z0, z1 = torch.randn(n, d, generator=g) + 2 * rank, torch.randn(n, d, generator=g)
    y0 = torch.randint(0, 3, (n,), generator=g)
    coupler = flowkit.couplers.build("exact_ot", global_batch=True)
    a, b = coupler.pair(z0, z1)
    a2, b2, y2 = coupler.pair(z0, z1, y0=y0)  # paired only within each label, globally
    halves = [(z0[: n // 2], z1[: n // 2]), (z0[n // 2 :], z1[n // 2 :])]
    pooled = list(flowkit.couplers.beyond_batch.OTPool(coupler, halves, k=2))  # both halves: one global solve
    from flowkit.train import TrainConfig, Trainer
    guard = ""
    try:  # the Trainer couples the global batch itself: the option must be refused there
        cfg = TrainConfig(max_steps=1, batch_size=8, device="cpu", progress=False)
        Trainer(torch.nn.Linear(d, d), lambda m, b, g: m(b.z0).sum(), z0, cfg, coupler=coupler)
    except ValueError as exc:
        guard = str(exc)
    torch.save({"z0": z0, "z1": z1, "y0": y0, "paired": b, "labelled": b2, "same": [a, a2, y2],
                "pooled": torch.cat([p[1] for p in pooled]), "guard": guard}, out)
    dist.destroy_process_group()
    """
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow  # two interpreters per case, like tests/core/train/test_ddp.py
@pytest.mark.parametrize("sizes", [(40, 40), (48, 33)])
def test_two_gloo_ranks_get_the_pairs_of_one_solve_over_the_global_batch(tmp_path, sizes):
    port, arg = str(_free_port()), ",".join(map(str, sizes))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", RANK_SCRIPT, str(r), port, str(tmp_path / f"{r}.pt"), arg],
            env=env,
            stderr=subprocess.PIPE,
            text=True,
        )
        for r in range(2)
    ]
    errors = [p.communicate(timeout=240)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errors
    parts = [torch.load(tmp_path / f"{r}.pt") for r in range(2)]
    z0 = torch.cat([p["z0"] for p in parts])
    z1 = torch.cat([p["z1"] for p in parts])
    y0 = torch.cat([p["y0"] for p in parts])
    single = flowkit.couplers.build("exact_ot")
    _, want = single.pair(z0, z1)
    _, want_labelled, _ = single.pair(z0, z1, y0=y0)
    got = torch.cat([p["paired"] for p in parts])
    assert torch.equal(got, want)
    assert torch.equal(torch.cat([p["labelled"] for p in parts]), want_labelled)
    assert torch.equal(torch.cat([p["pooled"] for p in parts]), want)  # halves of both ranks: one pool
    for p in parts:  # each rank keeps its own data rows and labels, in order
        a, a2, y2 = p["same"]
        assert torch.equal(a, p["z0"]) and torch.equal(a2, p["z0"]) and torch.equal(y2, p["y0"])
    assert all("global_batch" in p["guard"] for p in parts)
    # noise crosses ranks: rank 1's data (shifted by +2) is matched to rows drawn on rank 0 too
    assert not torch.equal(parts[0]["paired"].sort(0)[0], parts[0]["z1"].sort(0)[0])


def test_a_pool_of_k_batches_pairs_like_one_solve_over_their_union():
    g = torch.Generator().manual_seed(3)
    batches = [(torch.randn(32, 8, generator=g) + i, torch.randn(32, 8, generator=g)) for i in range(7)]
    labels = [torch.randint(0, 2, (32,), generator=g) for _ in range(7)]
    coupler = flowkit.couplers.build("exact_ot")
    out = list(OTPool(coupler, batches, k=3))
    assert len(out) == 7
    for start in (0, 3, 6):  # pools of 3, 3 and the last 1
        chunk = batches[start : start + 3]
        _, want = coupler.pair(torch.cat([b[0] for b in chunk]), torch.cat([b[1] for b in chunk]))
        got = torch.cat([o[1] for o in out[start : start + 3]])
        assert torch.equal(got, want)
        for (z0, _), (a, _) in zip(chunk, out[start : start + 3]):
            assert torch.equal(a, z0)
    with_labels = list(OTPool(coupler, [(*b, y) for b, y in zip(batches, labels)], k=7))
    _, want, _ = coupler.pair(
        torch.cat([b[0] for b in batches]), torch.cat([b[1] for b in batches]), y0=torch.cat(labels)
    )
    assert torch.equal(torch.cat([o[1] for o in with_labels]), want)
    assert all(torch.equal(o[2], y) for o, y in zip(with_labels, labels))
    # the pool's pairs are at least as cheap in total as the batches' own exact pairs
    one = sum(float(((b[0] - coupler.pair(*b)[1]) ** 2).sum()) for b in batches)
    pooled = sum(float(((o[0] - o[1]) ** 2).sum()) for o in out)
    assert pooled <= one + 1e-6


def test_bad_pools_and_one_process_global_batch():
    coupler = flowkit.couplers.build("exact_ot")
    with pytest.raises(ValueError, match="k must be a positive integer"):
        OTPool(coupler, [], k=0)
    with pytest.raises(ValueError, match=r"\(z0, z1\) or \(z0, z1, y0\)"):
        list(OTPool(coupler, [torch.zeros(3, 2)], k=2))
    z0, z1 = torch.randn(20, 3), torch.randn(20, 3)
    assert torch.equal(pair_global(coupler, z0, z1)[1], coupler.pair(z0, z1)[1])
    with pytest.raises(ValueError, match="option .global_batch. must be bool"):
        flowkit.couplers.build("exact_ot", global_batch="yes")
