"""Index samplers: they draw frame indices only; datamodules read the frames."""

from navlab.samplers.index import PlayIndex
from navlab.samplers.returns import (
    discounted_returns,
    episode_frames,
    normalize_returns,
    trim_zero_tails,
)
from navlab.samplers.som import SOMSampler
from navlab.samplers.tcn import TCNSampler, TripletIndices
from navlab.samplers.uniform import UniformSampler
from navlab.samplers.value_index import ValueIndex
from navlab.samplers.vep import TCNPlusSampler, VEPSampler
from navlab.samplers.vip import VIPSampler

__all__ = [
    "PlayIndex",
    "SOMSampler",
    "TCNPlusSampler",
    "TCNSampler",
    "TripletIndices",
    "UniformSampler",
    "VEPSampler",
    "VIPSampler",
    "ValueIndex",
    "discounted_returns",
    "episode_frames",
    "normalize_returns",
    "trim_zero_tails",
]
