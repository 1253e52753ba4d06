"""Action2Motion's action-recognition GRU, the feature extractor of the motion metrics.

GRU(J*3 -> 128, 2 layers) -> Linear(128, 30) -> tanh -> Linear(30, C). The 30-d tanh
output is the feature for FID / KID / precision / recall / diversity / multimodality;
the logits give accuracy. Parameter names (``recurrent``, ``linear1``, ``linear2``) and
shapes are those of the published HumanAct12 checkpoint, so its state dict loads as is.

The initial hidden state is zeros. Action2Motion (and ACTOR / MDM, which reuse it) draw it
from N(0, I) on every call, so the same motion gets different features on each call and
FID carries extra noise; zeros is the mean of that distribution and makes features a
function of the motion.
"""

from __future__ import annotations

import torch
from torch import nn

HIDDEN = 128
LAYERS = 2
EMBEDDING_DIM = 30


class ActionRecognizer(nn.Module):
    """GRU action classifier on flattened joint positions.

    Args:
        input_size: J * 3 (72 for SMPL-24, 63 for Bandai-Namco-2's 21 joints).
        num_classes: C.
        hidden_size / num_layers: 128 / 2 (Action2Motion).

    Example:
        >>> net = ActionRecognizer(63, 10)
        >>> net.features(torch.zeros(2, 60, 63)).shape
        torch.Size([2, 30])
    """

    def __init__(self, input_size: int, num_classes: int, hidden_size: int = HIDDEN, num_layers: int = LAYERS) -> None:
        super().__init__()
        self.input_size = int(input_size)
        self.num_classes = int(num_classes)
        self.recurrent = nn.GRU(self.input_size, hidden_size, num_layers, batch_first=True)
        self.linear1 = nn.Linear(hidden_size, EMBEDDING_DIM)
        self.linear2 = nn.Linear(EMBEDDING_DIM, self.num_classes)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, J*3) -> (B, 30): tanh(linear1(last GRU output)), zero initial state."""
        if x.dim() != 3 or x.shape[-1] != self.input_size:
            raise ValueError(f"x must be (B, T, {self.input_size}), got {tuple(x.shape)}")
        out, _ = self.recurrent(x)  # h0 = None -> zeros (deterministic, see module docstring)
        return torch.tanh(self.linear1(out[:, -1]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, J*3) -> (B, C) logits."""
        return self.linear2(self.features(x))
