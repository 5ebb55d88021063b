"""LightningModules for pretraining encoders and the memory model."""

from navlab.pretrain.bev_criteria import (
    BEVClassifierCriterion,
    BEVContrastiveCriterion,
    ReconstructionCriterion,
    VAECriterion,
)
from navlab.pretrain.criteria import TripletCriterion, VIPCriterion
from navlab.pretrain.encoder_module import EncoderPretrainModule
from navlab.pretrain.memory_module import MemoryPretrainModule
from navlab.pretrain.verify import check_artifact

__all__ = [
    "BEVClassifierCriterion",
    "BEVContrastiveCriterion",
    "EncoderPretrainModule",
    "MemoryPretrainModule",
    "ReconstructionCriterion",
    "TripletCriterion",
    "VAECriterion",
    "VIPCriterion",
    "check_artifact",
]
