"""Index samplers: they draw frame indices only; datamodules read the frames."""

from navlab.samplers.index import PlayIndex
from navlab.samplers.tcn import TCNSampler, TripletIndices

__all__ = ["PlayIndex", "TCNSampler", "TripletIndices"]
