"""Training script for the DDP tests; run with `torchrun --standalone --nproc_per_node=2`
or plain `python` (single process). Rank 0 writes RUN_DIR/final.pt.

usage: _ddp_script.py RUN_DIR [--resume] [--steps N] [--objective regression|fm|ot|dsm] [--workers N] [--pool K]

regression: a deterministic objective; fm: a sort coupler and flow matching with direct
torch.rand draws; ot: the registry's exact_ot coupler within labels and DerODE with
condition dropout (random t, t' and coins); dsm: VP denoising score matching without a
coupler (random t and noise drawn by the objective). --pool K: TrainConfig.pool_steps.
"""

from __future__ import annotations

import argparse
import json
import sys

import torch

torch.set_num_threads(1)

import flowkit  # noqa: E402
from flowkit.guidance import CondDropout  # noqa: E402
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


FIRST_DRAWS = []


def flow_matching(model, batch, generator):
    t = torch.rand(batch.z0.shape[0], generator=generator)
    if not FIRST_DRAWS:
        FIRST_DRAWS.append(t)
    zt = (1 - t[:, None]) * batch.z0 + t[:, None] * batch.z1
    return LossOutput(((model(torch.cat([zt, t[:, None]], 1)) - (batch.z1 - batch.z0)) ** 2).mean())


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--objective", default="regression")
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--pool", type=int, default=1)
    args = ap.parse_args(argv)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(256, 2, generator=g)
    torch.manual_seed(1)
    if args.objective == "regression":
        data = (x, torch.stack([x[:, 0] * x[:, 1], torch.sin(2 * x[:, 0])], 1))
        model = torch.nn.Sequential(torch.nn.Linear(2, 32), torch.nn.Tanh(), torch.nn.Linear(32, 2))
        objective, coupler = regression, None
    elif args.objective == "fm":
        data = x * 0.3 + 2.0
        model = torch.nn.Sequential(torch.nn.Linear(3, 32), torch.nn.Tanh(), torch.nn.Linear(32, 2))
        objective, coupler = flow_matching, SortCoupler()
    elif args.objective == "ot":
        labels = (x[:, 0] > 0).long() + (x[:, 1] > 0).long()  # 3 classes
        data = (x * 0.3 + 2.0, labels)
        model = flowkit.drifts.build("mlp", dim=2, hidden=32, depth=2, time_dim=16, num_classes=3)
        objective = CondDropout(flowkit.objectives.build("derode", lambda_cl=0.3), 0.3, num_classes=3)
        coupler = flowkit.couplers.build("exact_ot")
    else:
        data = x * 0.3 + 2.0
        model = flowkit.drifts.build("mlp", dim=2, hidden=32, depth=2, time_dim=16)
        objective, coupler = flowkit.objectives.build("dsm_vp"), None
    cfg = TrainConfig(
        max_steps=args.steps,
        batch_size=32,
        lr=1e-2,
        device="cpu",
        seed=5,
        checkpoint_every=10,
        log_every=1,
        progress=False,
        tensorboard=False,
        coupling_workers=args.workers,
        pool_steps=args.pool,
    )
    trainer = Trainer(model, objective, data, cfg, coupler=coupler, run_dir=args.run_dir)
    result = trainer.fit(resume=args.resume)
    if FIRST_DRAWS:
        torch.save(FIRST_DRAWS[0], f"{args.run_dir}/draws-{trainer.rank}.pt")
    if trainer.rank == 0:
        torch.save(
            {"model": trainer.model.state_dict(), "ema": trainer.ema_model.state_dict()}, f"{args.run_dir}/final.pt"
        )
        print(json.dumps({"world": trainer.world_size, "steps": result.steps, "loss": result.final_loss}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
