"""navlab: pretrain transferable visual encoders and reuse them, frozen, for RL."""

__version__ = "0.1.0"
