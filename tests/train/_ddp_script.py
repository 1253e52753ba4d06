"""Training script for the DDP tests; run with `torchrun --standalone --nproc_per_node=2`
or plain `python` (single process). Rank 0 writes RUN_DIR/final.pt.

usage: _ddp_script.py RUN_DIR [--resume] [--steps N] [--objective regression|fm]
"""
from __future__ import annotations

import argparse
import json
import sys

import torch

torch.set_num_threads(1)

from flowkit.train import TrainConfig, Trainer  # noqa: E402
from flowkit.types import LossOutput  # noqa: E402


class SortCoupler:
    def pair(self, z0, z1, y0=None, generator=None):
        perm = torch.empty(z0.shape[0], dtype=torch.long)
        perm[torch.argsort(z0[:, 0])] = torch.argsort(z1[:, 0])
        return (z0, z1[perm]) if y0 is None else (z0, z1[perm], y0)


def regression(model, batch, generator):
    x, y = batch
    return ((model(x) - y) ** 2).mean()


def flow_matching(model, batch, generator):
    t = torch.rand(batch.z0.shape[0], generator=generator)
    zt = (1 - t[:, None]) * batch.z0 + t[:, None] * batch.z1
    return LossOutput(((model(torch.cat([zt, t[:, None]], 1)) - (batch.z1 - batch.z0)) ** 2).mean())


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--objective", default="regression")
    args = ap.parse_args(argv)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(256, 2, generator=g)
    torch.manual_seed(1)
    if args.objective == "regression":
        data = (x, torch.stack([x[:, 0] * x[:, 1], torch.sin(2 * x[:, 0])], 1))
        model = torch.nn.Sequential(torch.nn.Linear(2, 32), torch.nn.Tanh(), torch.nn.Linear(32, 2))
        objective, coupler = regression, None
    else:
        data = x * 0.3 + 2.0
        model = torch.nn.Sequential(torch.nn.Linear(3, 32), torch.nn.Tanh(), torch.nn.Linear(32, 2))
        objective, coupler = flow_matching, SortCoupler()
    cfg = TrainConfig(max_steps=args.steps, batch_size=32, lr=1e-2, device="cpu", seed=5, checkpoint_every=10,
                      log_every=1, progress=False, tensorboard=False, coupling_workers=0)
    trainer = Trainer(model, objective, data, cfg, coupler=coupler, run_dir=args.run_dir)
    result = trainer.fit(resume=args.resume)
    if trainer.rank == 0:
        torch.save({"model": trainer.model.state_dict(), "ema": trainer.ema_model.state_dict()}, f"{args.run_dir}/final.pt")
        print(json.dumps({"world": trainer.world_size, "steps": result.steps, "loss": result.final_loss}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
