"""Pure loss functions for encoder pretraining: no sampling, no I/O, no module state.

Every function takes tensors, returns a scalar tensor and raises ValueError on bad shapes
or arguments.
"""

from navlab.objectives.infonce import info_nce_loss
from navlab.objectives.mdn import mdn_nll
from navlab.objectives.metric import contrastive_loss, soft_nearest_neighbor_loss, triplet_loss
from navlab.objectives.reconstruction import (
    bce_reconstruction_loss,
    contrastive_reconstruction_loss,
    elbo_loss,
)
from navlab.objectives.vip import vip_loss

__all__ = [
    "bce_reconstruction_loss",
    "contrastive_loss",
    "contrastive_reconstruction_loss",
    "elbo_loss",
    "info_nce_loss",
    "mdn_nll",
    "soft_nearest_neighbor_loss",
    "triplet_loss",
    "vip_loss",
]
