"""Motion evaluation: action-recognition evaluators and the paper's metric protocol.

- :func:`load_evaluator` ("bandai-namco-2": trained once on the train split and cached;
  "humanact12": the pretrained Action2Motion checkpoint) -> :class:`MotionEvaluator`
  with ``.features(x (B, 60, J, 3)) -> (B, 30)`` and ``.logits(x)``.
- :func:`train_evaluator`: the training recipe (``flowkit-motion train-evaluator``).
- :func:`measure_plausibility`: foot skating, standing-foot movement, floor contact,
  acceleration, jerk and bone-length constancy of motions, per motion and per action
  (:class:`Plausibility`).
- :func:`evaluate_samples` (alias :func:`evaluate_motions`): FID, KID, precision, recall,
  diversity (+ accuracy, multimodality for labelled samples) with 95% intervals, and a
  "Real" row; :func:`to_markdown`, :func:`write_result`.

Definitions and protocol: docs/metrics.md.
"""

from flowkit_motion.eval.evaluator import MotionEvaluator, load_humanact12_evaluator
from flowkit_motion.eval.model import ActionRecognizer
from flowkit_motion.eval.plausibility import Plausibility, measure_plausibility
from flowkit_motion.eval.pools import real_pool
from flowkit_motion.eval.protocol import evaluate_motions, evaluate_samples, to_markdown, write_result
from flowkit_motion.eval.registry import cached_path, load_evaluator
from flowkit_motion.eval.train import TrainEvaluatorConfig, train_evaluator

__all__ = [
    "ActionRecognizer",
    "MotionEvaluator",
    "Plausibility",
    "TrainEvaluatorConfig",
    "cached_path",
    "evaluate_motions",
    "evaluate_samples",
    "load_evaluator",
    "load_humanact12_evaluator",
    "measure_plausibility",
    "real_pool",
    "to_markdown",
    "train_evaluator",
    "write_result",
]
