"""A small real training run, used by the tests as a subprocess (killed, signalled, resumed).

usage: python _train_script.py RUN_DIR [--resume] [--steps N] [--sleep S] [--workers W] [--nan-at K]
Writes RUN_DIR/final.pt (model and EMA state dicts) when training completes.
"""

from __future__ import annotations

import argparse
import sys
import time

import torch

torch.set_num_threads(1)  # the machine is shared; also keeps the CPU result bitwise stable

from flowkit.train import TrainConfig, Trainer  # noqa: E402
from flowkit.types import LossOutput  # noqa: E402


class SortCoupler:
    """Exact 1-D-projection OT stand-in: pairs rows by the rank of their first coordinate."""

    def pair(self, z0, z1, y0=None, generator=None):
        perm = torch.empty_like(torch.argsort(z0[:, 0]))
        perm[torch.argsort(z0[:, 0])] = torch.argsort(z1[:, 0])
        return (z0, z1[perm]) if y0 is None else (z0, z1[perm], y0)


class Drift(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.net = torch.nn.Sequential(
            torch.nn.Linear(3, 32), torch.nn.SiLU(), torch.nn.Dropout(0.1), torch.nn.Linear(32, 2)
        )

    def forward(self, z, t, cond=None):
        return self.net(torch.cat([z, t[:, None]], 1))


def make_objective(sleep: float, nan_at: int):
    calls = {"n": 0}

    def flow_matching(model, batch, generator):
        calls["n"] += 1
        if sleep:
            time.sleep(sleep)  # stretches the run so a kill lands mid-training; math unchanged
        t = torch.rand(batch.z0.shape[0], generator=generator)
        zt = (1 - t[:, None]) * batch.z0 + t[:, None] * batch.z1
        loss = ((model(zt, t) - (batch.z1 - batch.z0)) ** 2).mean()
        if calls["n"] == nan_at:
            loss = loss * float("nan")
        return LossOutput(loss, {"t_mean": float(t.mean())})

    return flow_matching


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--steps", type=int, default=120)
    ap.add_argument("--sleep", type=float, default=0.0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--nan-at", type=int, default=0)
    args = ap.parse_args(argv)
    g = torch.Generator().manual_seed(123)
    data = torch.cat([torch.randn(300, 2, generator=g) * 0.3 + 2.0, torch.randn(300, 2, generator=g) * 0.3 - 2.0])
    torch.manual_seed(7)
    model = Drift()
    cfg = TrainConfig(
        max_steps=args.steps,
        batch_size=32,
        lr=3e-3,
        seed=11,
        device="cpu",
        checkpoint_every=7,
        keep_last=2,
        log_every=1,
        progress=False,
        tensorboard=False,
        coupling_workers=args.workers,
        grad_clip=5.0,
        lr_schedule="step",
        lr_step_epochs=2,
        lr_gamma=0.9,
        ema_decay=0.99,
    )
    trainer = Trainer(
        model, make_objective(args.sleep, args.nan_at), data, cfg, coupler=SortCoupler(), run_dir=args.run_dir
    )
    result = trainer.fit(resume=args.resume)
    if not result.interrupted:
        torch.save(
            {"model": trainer.model.state_dict(), "ema": trainer.ema_model.state_dict()}, f"{args.run_dir}/final.pt"
        )
    print(f"done steps={result.steps} interrupted={result.interrupted}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
