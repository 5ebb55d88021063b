"""LightningModules for pretraining encoders."""

from navlab.pretrain.criteria import ReconstructionCriterion, TripletCriterion
from navlab.pretrain.encoder_module import EncoderPretrainModule
from navlab.pretrain.verify import check_artifact

__all__ = [
    "EncoderPretrainModule",
    "ReconstructionCriterion",
    "TripletCriterion",
    "check_artifact",
]
