"""Reports and figures aggregated from the outputs of navlab runs."""

from navlab.figures.aggregate import aggregate_runs, confidence_interval, write_curves_report
from navlab.figures.metrics import episode_weighted_mean, read_metrics, smooth_rewards
from navlab.figures.tables import aggregate_tables, json_value, write_tables_report

__all__ = [
    "aggregate_runs",
    "aggregate_tables",
    "confidence_interval",
    "episode_weighted_mean",
    "json_value",
    "read_metrics",
    "smooth_rewards",
    "write_curves_report",
    "write_tables_report",
]
