"""LightningModules for pretraining encoders."""

from navlab.pretrain.criteria import ReconstructionCriterion, TripletCriterion, VIPCriterion
from navlab.pretrain.encoder_module import EncoderPretrainModule
from navlab.pretrain.verify import check_artifact

__all__ = [
    "EncoderPretrainModule",
    "ReconstructionCriterion",
    "TripletCriterion",
    "VIPCriterion",
    "check_artifact",
]
