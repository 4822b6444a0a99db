"""Pure evaluation metrics of WAT (paper Sec. 3.3 eq. 8, Sec. 4.2 eq. 9–12).

What the official evaluation computes, quirks included: ``docs/official-code.md`` ("Evaluation protocol" and the
"Evaluation: ..." sections after it).
"""

from wat.metrics.accuracy import accuracy
from wat.metrics.ade import ade, ade_dtw
from wat.metrics.diversity import diversity, diversity_dtw
from wat.metrics.dtw import dtw, dtw_fastdtw
from wat.metrics.fid import feature_statistics, frechet_distance
from wat.metrics.stats import ci95, format_mean_std, mean_std
from wat.metrics.stop import calibrate_threshold, end_errors, stop_frames, stop_lengths, threshold_grid, window_variance

__all__ = [
    "accuracy",
    "ade",
    "ade_dtw",
    "calibrate_threshold",
    "ci95",
    "diversity",
    "diversity_dtw",
    "dtw",
    "dtw_fastdtw",
    "end_errors",
    "feature_statistics",
    "format_mean_std",
    "frechet_distance",
    "mean_std",
    "stop_frames",
    "stop_lengths",
    "threshold_grid",
    "window_variance",
]
