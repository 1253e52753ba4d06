from __future__ import annotations

import hashlib
import io
import random

import pytest
import torch

from flowkit.train import CheckpointError, latest_valid_checkpoint, load_checkpoint, save_checkpoint


class NotAllowed:
    """A class a weights_only load must refuse to construct."""


def _state():
    return {"step": 3, "model": {"w": torch.arange(2000, dtype=torch.float32)}, "note": "x"}


def test_round_trip_is_plain_torch_file(tmp_path):
    p = save_checkpoint(_state(), tmp_path / "ckpt-00000003.pt")
    assert torch.equal(load_checkpoint(p)["model"]["w"], _state()["model"]["w"])
    # an ordinary torch.load opens it too (the checksum trailer is ignored by the zip reader)
    assert torch.load(p, weights_only=True)["step"] == 3
    assert [x.name for x in tmp_path.iterdir()] == ["ckpt-00000003.pt"]  # no temp left


def test_every_flipped_byte_and_every_truncation_is_detected(tmp_path):
    p = save_checkpoint(_state(), tmp_path / "c.pt")
    raw = p.read_bytes()
    rng = random.Random(0)
    for pos in rng.sample(range(len(raw)), 40) + [0, len(raw) - 1]:
        p.write_bytes(raw[:pos] + bytes([raw[pos] ^ (1 << rng.randrange(8))]) + raw[pos + 1 :])
        with pytest.raises(CheckpointError, match="c.pt"):
            load_checkpoint(p)
    for cut in (1, 100, len(raw) // 2, len(raw) - 1):
        p.write_bytes(raw[:cut])
        with pytest.raises(CheckpointError, match="c.pt"):
            load_checkpoint(p)


def test_a_file_that_would_run_code_is_refused(tmp_path):
    buf = io.BytesIO()
    torch.save({"format": "flowkit-checkpoint", "format_version": 1, "evil": NotAllowed()}, buf)
    payload = buf.getvalue()  # a valid digest: only weights_only stands in the way
    trailer = b"\nFLOWKIT-SHA256:" + hashlib.sha256(payload).hexdigest().encode() + b"\n"
    (tmp_path / "c.pt").write_bytes(payload + trailer)
    with pytest.raises(CheckpointError, match="c.pt"):
        load_checkpoint(tmp_path / "c.pt")


def test_latest_valid_skips_and_quarantines(tmp_path):
    for step in (2, 4, 6):
        save_checkpoint({**_state(), "step": step}, tmp_path / f"ckpt-{step:08d}.pt")
    (tmp_path / "ckpt-00000006.pt").write_bytes(b"garbage")
    with pytest.warns(UserWarning, match="ckpt-00000006.pt"):
        path, state = latest_valid_checkpoint(tmp_path)
    assert state["step"] == 4 and path.name == "ckpt-00000004.pt"
    assert (tmp_path / "ckpt-00000006.pt.corrupt").read_bytes() == b"garbage"
