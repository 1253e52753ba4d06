"""flowkit_motion: human-motion synthesis on flowkit (DSDFM and its baselines).

Sub-packages: ``data`` (BVH, skeletons, datasets), ``models`` (motion VQ-VAE),
``eval`` (action-recognition evaluators and motion metrics), ``render`` (stick figures),
``cli`` (the ``flowkit-motion`` command), ``configs`` (one TOML per method).
"""
__version__ = "0.1.0"
from flowkit_motion.api import load  # noqa: E402,F401  (flowkit_motion.load(run_dir) -> pipeline)
from flowkit_motion.api import load_pretrained  # noqa: E402,F401  (a model shipped in flowkit_motion/pretrained)
