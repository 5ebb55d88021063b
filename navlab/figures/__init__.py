"""Reports and figures aggregated from the outputs of navlab runs."""

from navlab.figures.metrics import episode_weighted_mean, read_metrics, smooth_rewards

__all__ = ["episode_weighted_mean", "read_metrics", "smooth_rewards"]
