"""Feature-level generative metrics (torch, float64 inside), each checked and vectorised.

- :func:`fid` / :func:`frechet_distance`: Frechet distance of Gaussian fits.
- :func:`kid`: unbiased MMD^2, cubic polynomial kernel, averaged over subsets.
- :func:`precision_recall`: k-NN manifold precision and recall (k = 3).
- :func:`diversity` (S_d = 200 pairs), :func:`multimodality` (S_l = 20 pairs per class).
- :func:`accuracy`.
- :func:`repeat` / :func:`mean_interval`: R repeats, mean and 95% interval 1.96 std / sqrt(R).

Definitions and the evaluation protocol: docs/metrics.md.
"""

from flowkit.metrics.accuracy import accuracy, confusion_matrix
from flowkit.metrics.diversity import diversity, multimodality
from flowkit.metrics.fid import feature_stats, fid, frechet_distance, trace_sqrt_product
from flowkit.metrics.kid import kid, polynomial_kernel, stratified_mmd2
from flowkit.metrics.precision_recall import knn_radii, precision_recall
from flowkit.metrics.repeats import Estimate, mean_interval, repeat

__all__ = [
    "Estimate",
    "accuracy",
    "confusion_matrix",
    "diversity",
    "feature_stats",
    "fid",
    "frechet_distance",
    "kid",
    "knn_radii",
    "mean_interval",
    "multimodality",
    "polynomial_kernel",
    "precision_recall",
    "repeat",
    "stratified_mmd2",
    "trace_sqrt_product",
]
