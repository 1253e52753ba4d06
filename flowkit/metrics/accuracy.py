"""Classification accuracy of an action recogniser on (generated) motions."""

from __future__ import annotations

from typing import Any

import torch

from flowkit.metrics._common import int_labels


def accuracy(predictions: Any, labels: Any) -> float:
    """Fraction of rows whose prediction equals the label.

    Args:
        predictions: (N, C) logits / probabilities (argmax taken) or (N,) predicted classes.
        labels: (N,) integer target classes.

    Returns:
        Accuracy in [0, 1].

    Example:
        >>> accuracy(torch.tensor([[2.0, 1.0], [0.0, 3.0]]), torch.tensor([0, 0]))
        0.5
    """
    if not isinstance(predictions, torch.Tensor):
        raise ValueError(f"predictions must be a torch.Tensor, got {type(predictions).__name__}")
    if predictions.dim() == 2:
        if not predictions.is_floating_point():
            raise ValueError(f"2-d predictions must be floating logits, got dtype {predictions.dtype}")
        if not bool(torch.isfinite(predictions).all()):
            raise ValueError("predictions (logits) contain NaN or inf")
        pred = predictions.argmax(1)
    elif predictions.dim() == 1:
        pred = int_labels(predictions, predictions.shape[0], "predictions")
    else:
        raise ValueError(f"predictions must be (N, C) logits or (N,) classes, got shape {tuple(predictions.shape)}")
    if pred.shape[0] == 0:
        raise ValueError("predictions is empty")
    labels = int_labels(labels, pred.shape[0])
    return float((pred == labels).double().mean())


def confusion_matrix(predictions: Any, labels: Any, num_classes: int) -> torch.Tensor:
    """(C, C) counts: row = true class, column = predicted class."""
    pred = predictions.argmax(1) if predictions.dim() == 2 else predictions
    labels = int_labels(labels, pred.shape[0])
    pred = int_labels(pred, pred.shape[0], "predictions")
    if int(max(labels.max(), pred.max())) >= num_classes:
        raise ValueError(f"a class index is >= num_classes={num_classes}")
    return torch.bincount(labels * num_classes + pred, minlength=num_classes * num_classes).view(
        num_classes, num_classes
    )
