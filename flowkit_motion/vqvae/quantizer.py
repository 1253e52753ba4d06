"""Vector quantiser with the stabilisers of T2M-GPT: EMA codebook, dead-code reset, data init.

The codebook maps each latent vector to its nearest code (Euclidean). Gradients reach the
encoder through the straight-through estimator ``z + sg(zq - z)``. The two VQ terms of the
paper's eq. 3 are returned separately:

- ``codebook_loss = ||zq - sg(z)||^2`` trains the codebook (only when ``ema=False``; with
  ``ema=True`` the codebook is a buffer moved by exponential moving averages of the
  assigned encoder outputs, and the term is reported but carries no gradient);
- ``commit_loss = ||sg(zq) - z||^2`` pulls the encoder towards its codes (weighted by beta
  in :class:`flowkit_motion.vqvae.MotionVQVAE`).

Both are means over the (B, L, D) latent elements.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from flowkit.checks import check_nonnegative, check_positive_int, check_tensor


@dataclass
class QuantizeStats:
    """What :meth:`VectorQuantizer.forward` reports besides ``zq`` and the codes.

    Attributes:
        codebook_loss: ||zq - sg(z)||^2, mean over elements (no gradient when EMA is on).
        commit_loss: ||sg(zq) - z||^2, mean over elements (gradient to the encoder).
        perplexity: exp(entropy) of this batch's code histogram (1 = collapse, K = uniform).
        used_codes: number of distinct codes in this batch.
        reset_codes: number of dead codes re-initialised by this call (training only).
    """

    codebook_loss: torch.Tensor
    commit_loss: torch.Tensor
    perplexity: torch.Tensor
    used_codes: int
    reset_codes: int = 0


class VectorQuantizer(nn.Module):
    """Nearest-neighbour codebook with optional EMA updates and dead-code reset.

    Args:
        num_codes: codebook size K (paper: 512).
        code_dim: dimension D of each code (paper: 512).
        ema: update the codebook by EMA of assigned encoder outputs (T2M-GPT) instead of by
            the gradient of the codebook loss.
        decay: EMA decay of the code counts / sums (also used for the usage statistics).
        reset_dead: replace codes whose EMA usage count falls below ``reset_threshold`` by
            random encoder outputs of the current batch (T2M-GPT's code reset).
        reset_threshold: EMA assignments per batch under which a code counts as dead; new
            and reset codes start at this count. T2M-GPT uses 1.0 with ~4096 latents per
            batch for 512 codes (8 per code); scale it with latents-per-batch / num_codes.
        init_from_data: initialise the whole codebook from random encoder outputs of the
            first training batch (avoids an initial collapse onto a few codes).
        eps: Laplace smoothing of the EMA counts.

    Example:
        >>> vq = VectorQuantizer(num_codes=16, code_dim=4)
        >>> zq, codes, stats = vq(torch.randn(2, 5, 4))
        >>> zq.shape, codes.shape
        (torch.Size([2, 5, 4]), torch.Size([2, 5]))
    """

    def __init__(
        self,
        num_codes: int = 512,
        code_dim: int = 512,
        ema: bool = True,
        decay: float = 0.99,
        reset_dead: bool = True,
        reset_threshold: float = 1.0,
        init_from_data: bool = True,
        eps: float = 1e-5,
    ) -> None:
        super().__init__()
        self.num_codes = check_positive_int(num_codes, "num_codes")
        self.code_dim = check_positive_int(code_dim, "code_dim")
        decay = check_nonnegative(decay, "decay")
        if not decay < 1.0:
            raise ValueError(f"decay must lie in [0, 1), got {decay!r}")
        self.decay = decay
        self.reset_threshold = check_nonnegative(reset_threshold, "reset_threshold")
        self.eps = check_nonnegative(eps, "eps")
        self.ema = bool(ema)
        self.reset_dead = bool(reset_dead)
        self.init_from_data = bool(init_from_data)
        # a fresh or reset code starts with this EMA count: at the threshold (as in T2M-GPT,
        # where both are 1) a code that then goes unused is reset again at the next batch
        self.credit = self.reset_threshold if (self.reset_dead and self.reset_threshold > 0) else 1.0
        init = torch.randn(num_codes, code_dim) / code_dim**0.5
        if self.ema:
            self.register_buffer("codebook", init)
            self.register_buffer("ema_sum", init * self.credit)
        else:
            self.codebook = nn.Parameter(init)
        # EMA of per-code assignment counts: drives EMA updates, dead-code reset and reports
        self.register_buffer("ema_count", torch.full((num_codes,), self.credit))
        self.register_buffer("initialised", torch.tensor(not self.init_from_data))

    # ------------------------------------------------------------------ core
    def nearest(self, z: torch.Tensor) -> torch.Tensor:
        """Index of the nearest code for each row of ``z`` (N, D) -> (N,) long."""
        cb = self.codebook
        # ||z||^2 is constant per row, so argmin(||c||^2 - 2 z.c) is the nearest code
        dist = (cb * cb).sum(1)[None, :] - 2.0 * (z @ cb.t())
        return dist.argmin(dim=1)

    def lookup(self, codes: torch.Tensor) -> torch.Tensor:
        """Codes (any shape, long) -> code vectors (..., D)."""
        if codes.dtype != torch.long:
            raise ValueError(f"codes must be a LongTensor, got dtype {codes.dtype}")
        if codes.numel() and (int(codes.min()) < 0 or int(codes.max()) >= self.num_codes):
            raise ValueError(
                f"codes must lie in [0, {self.num_codes}), got range [{int(codes.min())}, {int(codes.max())}]"
            )
        return self.codebook[codes]

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, QuantizeStats]:
        """Quantise ``z`` (..., D).

        Args:
            z: encoder output, last dimension ``code_dim``.

        Returns:
            (zq, codes, stats): ``zq`` has z's shape and carries straight-through gradients
            to ``z``; ``codes`` has z's shape without the last dimension.
        """
        check_tensor(z, "z", min_dim=2)
        if z.shape[-1] != self.code_dim:
            raise ValueError(f"z must have last dimension code_dim={self.code_dim}, got shape {tuple(z.shape)}")
        flat = z.reshape(-1, self.code_dim)
        if self.training and not bool(self.initialised):
            self._init_codebook(flat.detach())
        codes = self.nearest(flat.detach())
        onehot_counts = torch.bincount(codes, minlength=self.num_codes).to(flat.dtype)
        reset = 0
        if self.training:
            reset = self._update(flat.detach(), codes, onehot_counts)
            if reset:
                codes = self.nearest(flat.detach())
                onehot_counts = torch.bincount(codes, minlength=self.num_codes).to(flat.dtype)
        zq_flat = self.codebook[codes]
        codebook_loss = (zq_flat - flat.detach()).pow(2).mean()
        commit_loss = (zq_flat.detach() - flat).pow(2).mean()
        probs = onehot_counts / onehot_counts.sum()
        perplexity = torch.exp(-(probs * torch.log(probs + 1e-10)).sum())
        zq = flat + (zq_flat - flat).detach()  # straight-through estimator
        stats = QuantizeStats(codebook_loss, commit_loss, perplexity.detach(), int((onehot_counts > 0).sum()), reset)
        return zq.reshape(z.shape), codes.reshape(z.shape[:-1]), stats

    # ------------------------------------------------------------ training
    @torch.no_grad()
    def _init_codebook(self, flat: torch.Tensor) -> None:
        self.codebook.data.copy_(self._random_rows(flat, self.num_codes))
        if self.ema:
            self.ema_sum.copy_(self.codebook * self.credit)
        self.ema_count.fill_(self.credit)
        self.initialised.fill_(True)

    @staticmethod
    def _random_rows(flat: torch.Tensor, n: int) -> torch.Tensor:
        # sample with replacement when the batch has fewer vectors than requested; a small
        # jitter keeps duplicated rows from being exact ties
        idx = torch.randint(0, flat.shape[0], (n,), device=flat.device)
        rows = flat[idx]
        if flat.shape[0] < n:
            rows = rows + 0.01 * rows.std() * torch.randn_like(rows)
        return rows

    @torch.no_grad()
    def _update(self, flat: torch.Tensor, codes: torch.Tensor, counts: torch.Tensor) -> int:
        d = self.decay
        self.ema_count.mul_(d).add_(counts, alpha=1 - d)
        if self.ema:
            sums = torch.zeros_like(self.ema_sum).index_add_(0, codes, flat)
            self.ema_sum.mul_(d).add_(sums, alpha=1 - d)
            n = self.ema_count.sum()
            smoothed = (self.ema_count + self.eps) / (n + self.num_codes * self.eps) * n
            self.codebook.copy_(self.ema_sum / smoothed[:, None])
        if not self.reset_dead:
            return 0
        dead = self.ema_count < self.reset_threshold
        n_dead = int(dead.sum())
        if n_dead == 0:
            return 0
        new = self._random_rows(flat, n_dead)
        self.codebook.data[dead] = new
        if self.ema:
            self.ema_sum[dead] = new * self.credit
        self.ema_count[dead] = self.credit
        return n_dead

    @torch.no_grad()
    def usage(self) -> dict[str, float]:
        """Codebook usage from the EMA counts (a running window of ~1/(1-decay) batches).

        Returns:
            dict with ``used_codes`` (EMA count >= threshold), ``dead_codes`` (the rest) and
            ``perplexity`` of the EMA usage distribution.
        """
        c = self.ema_count
        p = c / c.sum()
        thr = self.reset_threshold if self.reset_threshold > 0 else 1e-3
        used = int((c >= thr).sum())
        return {
            "used_codes": float(used),
            "dead_codes": float(self.num_codes - used),
            "perplexity": float(torch.exp(-(p * torch.log(p + 1e-10)).sum())),
        }
