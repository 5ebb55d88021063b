"""Reports and figures aggregated from the outputs of navlab runs."""

from navlab.figures.aggregate import aggregate_runs, confidence_interval, write_curves_report
from navlab.figures.metrics import episode_weighted_mean, read_metrics, smooth_rewards

__all__ = [
    "aggregate_runs",
    "confidence_interval",
    "episode_weighted_mean",
    "read_metrics",
    "smooth_rewards",
    "write_curves_report",
]
