"""Evaluating a frozen encoder without RL: a linear value probe and a PCA picture."""

from navlab.probes.embedding_plot import pca, plot_embedding_pca
from navlab.probes.play_probe import probe_play
from navlab.probes.value_probe import embed_frames, value_probe

__all__ = ["embed_frames", "pca", "plot_embedding_pca", "probe_play", "value_probe"]
