"""Style in the latent against style in the motion: a style classifier on (noisy) latents,
and classifier guidance by it.

A small classifier p(style | z_t, t) is trained on the run's training latents along the
flow's own path, z_t = (1 - t) z0 + t eps. It then scores (a) real test latents: how much
style the latent space holds before the decoder; (b) generated latents, unguided and
with classifier guidance (Dhariwal & Nichol 2021) at scales w: the score of the path is
shifted by w * grad log p(style | z_t), which for the velocity v = E[z1 - z0 | z_t] is

    v_w = v - w * t / (1 - t) * grad_z log p(style | z_t, t)     (t / (1 - t) capped)

Each row also gives the decoded motions' style accuracy by the style evaluator (trained on
motions, not on latents), so a row whose latent score rises while the decoded one does not
shows a push the latent classifier believes and the motion does not carry.

    python benchmarks/studies/style_latent_classifier.py --pretrained bandai-namco-2
    python benchmarks/studies/style_latent_classifier.py --run runs/quality-deep4 --scales 0,2

Uses the bandai-namco-2 action and style evaluators (the shipped ones with ``--pretrained``,
else the cached ones); the run's own sampler and guidance unless ``--guidance`` is given.
Each guided step costs one extra classifier forward and backward pass.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Optional

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from flowkit.objectives.derode import interpolate
from flowkit.sde.base import expand_as_batch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared helpers
from common import add_source_arguments, load_source, print_header, split_latents, styles_missing  # noqa: E402


class NoisyLatentClassifier(nn.Module):
    """Logits of K classes from a flattened latent z_t and its time t (an MLP)."""

    def __init__(self, size: int, classes: int, hidden: int = 512) -> None:
        super().__init__()
        self.time = nn.Sequential(nn.Linear(1, 64), nn.SiLU(), nn.Linear(64, hidden))
        self.inp = nn.Linear(size, hidden)
        self.body = nn.Sequential(
            nn.SiLU(),
            nn.Linear(hidden, hidden),
            nn.SiLU(),
            nn.Linear(hidden, hidden),
            nn.SiLU(),
            nn.Linear(hidden, classes),
        )

    def forward(self, z: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return self.body(self.inp(z.flatten(1)) + self.time(t[:, None]))


def noisy(z0: torch.Tensor, t: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """z_t on the flow's path from ``z0`` to fresh N(0, I) noise."""
    return interpolate(z0, torch.randn(z0.shape, generator=generator), t)


def train_classifier(z: torch.Tensor, y: np.ndarray, steps: int, seed: int) -> NoisyLatentClassifier:
    labels = torch.as_tensor(y, dtype=torch.long)
    clf = NoisyLatentClassifier(z[0].numel(), int(labels.max()) + 1)
    opt = torch.optim.AdamW(clf.parameters(), lr=1e-3, weight_decay=1e-2)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=1e-3, total_steps=steps, pct_start=0.05)
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        idx = torch.randint(len(z), (256,), generator=g)
        t = torch.rand(256, generator=g)
        loss = F.cross_entropy(clf(noisy(z[idx], t, g), t), labels[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    return clf.eval()


class ClassifierGuided(nn.Module):
    """``model(z, t, cond)`` with classifier guidance towards column ``col`` of ``cond``."""

    def __init__(self, model: nn.Module, clf: nn.Module, scale: float, col: int, cap: float) -> None:
        super().__init__()
        self.model, self.clf, self.scale, self.col, self.cap = model, clf, scale, col, cap

    def forward(self, z: torch.Tensor, t: torch.Tensor, cond: Optional[torch.Tensor] = None) -> torch.Tensor:
        v = self.model(z, t, cond)
        if self.scale == 0:
            return v
        tt = t.expand(z.shape[0]) if t.dim() else t.new_full((z.shape[0],), float(t))
        with torch.enable_grad():
            zz = z.detach().requires_grad_(True)
            logp = F.log_softmax(self.clf(zz, tt), 1).gather(1, cond[:, self.col : self.col + 1]).sum()
            (grad,) = torch.autograd.grad(logp, zz)
        k = expand_as_batch((tt / (1 - tt).clamp_min(1e-6)).clamp_max(self.cap), z)
        return v - self.scale * k * grad


def main(argv: Optional[list[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_source_arguments(ap)
    ap.add_argument("--n", type=int, default=1000, help="generated samples (default 1000)")
    ap.add_argument("--scales", default="0,1,2,4", help="classifier-guidance scales (default 0,1,2,4)")
    ap.add_argument("--cap", type=float, default=20.0, help="cap of t / (1 - t) near the noise (default 20)")
    ap.add_argument("--guidance", type=float, default=None, help="classifier-free guidance (default: the run's)")
    ap.add_argument("--classifier-steps", type=int, default=3000, help="classifier training steps (default 3000)")
    ap.add_argument("--train-per-clip", type=int, default=8, help="random windows per training clip (default 8)")
    ap.add_argument("--test-per-clip", type=int, default=2, help="random windows per test clip (default 2)")
    a = ap.parse_args(argv)
    try:
        scales = [float(s) for s in a.scales.split(",")]
    except ValueError:
        print(f"error: --scales must be comma-separated numbers, got {a.scales!r}", file=sys.stderr)
        return 2
    from flowkit_motion.method.stage2 import sample_latents, sampler_for

    pipe, action_ev, style_ev = load_source(a)
    if styles_missing(pipe, a):
        return 2
    rng = np.random.default_rng(a.seed)
    z_train, _, s_train = split_latents(pipe, "train", a.train_per_clip, rng)
    z_test, a_test, s_test = split_latents(pipe, "test", a.test_per_clip, rng)
    start = time.perf_counter()
    torch.manual_seed(a.seed)
    clf = train_classifier(z_train, s_train, a.classifier_steps, a.seed)
    train_s = time.perf_counter() - start

    def scores(z: torch.Tensor, actions: np.ndarray, styles: np.ndarray) -> tuple[float, float, float]:
        with torch.no_grad():
            latent = float((clf(z, torch.zeros(len(z))).argmax(1).numpy() == styles).mean())
            x = pipe.decode(z)
            return (
                latent,
                float((style_ev.logits(x).argmax(1).numpy() == styles).mean()),
                float((action_ev.logits(x).argmax(1).numpy() == actions).mean()),
            )

    print_header()
    built, _ = sampler_for(pipe.config, None)
    cfg = pipe.config["stage2"].get("guidance", 1.0) if a.guidance is None else a.guidance
    print(
        f"source {a.run or a.pretrained}, {pipe.describe_sampler()}, classifier-free guidance {cfg}; "
        f"classifier: {len(z_train)} training latents, {a.classifier_steps} steps ({train_s:.0f} s); "
        f"{len(z_test)} test latents, {a.n} generated"
    )
    g = torch.Generator().manual_seed(a.seed + 1)
    with torch.no_grad():
        by_t = [
            float(
                (
                    clf(noisy(z_test, torch.full((len(z_test),), t), g), torch.full((len(z_test),), t))
                    .argmax(1)
                    .numpy()
                    == s_test
                ).mean()
            )
            for t in (0.3, 0.5, 0.7, 0.9)
        ]
    print(
        "classifier accuracy on noisy real test latents, t = 0.3 / 0.5 / 0.7 / 0.9: "
        + " / ".join(f"{v:.3f}" for v in by_t)
    )
    print(f"{'latents':34s} {'latent style acc.':>18s} {'decoded style acc.':>19s} {'decoded action acc.':>20s}")
    print(
        f"{'real test windows':34s} "
        + " ".join(f"{v:>{w}.3f}" for v, w in zip(scores(z_test, a_test, s_test), (18, 19, 20)))
    )
    labels = pipe.labels_for(a.n)
    actions, styles = pipe.split_condition(labels, a.n)
    col = pipe.factors.index("style")
    for w in scales:
        model = ClassifierGuided(pipe.guided_model(a.guidance), clf, w, col, a.cap)
        z, _ = sample_latents(
            model,
            built,
            a.n,
            pipe.latent_shape,
            labels,
            generator=torch.Generator().manual_seed(a.seed),
            device=pipe.device,
        )
        name = f"generated, classifier guidance {w:g}"
        print(
            f"{name:34s} " + " ".join(f"{v:>{w_}.3f}" for v, w_ in zip(scores(z, actions, styles), (18, 19, 20))),
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
