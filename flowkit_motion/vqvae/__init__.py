"""Motion models of flowkit_motion: the DSDFM stage-1 VQ-VAE, its presets and its training."""

from .blocks import JointTransformer
from .losses import VQVAEOutput
from .model import MotionVQVAE
from .objective import mpjpe, vqvae_objective
from .quantizer import QuantizeStats, VectorQuantizer

__all__ = [
    "JointTransformer",
    "MotionVQVAE",
    "QuantizeStats",
    "VQVAEOutput",
    "VectorQuantizer",
    "mpjpe",
    "vqvae_objective",
]
