# R3M's ResNet-50 (Nair et al. 2022), rebuilt from torchvision; nothing is downloaded.
# checkpoint: a local copy of R3M's model.pt for "resnet50" (facebookresearch/r3m load_r3m stores
# it as ~/.r3m/r3m_50/model.pt: {"r3m": state dict}, keys "module.convnet.*"), or a state dict of
# the ResNet-50 trunk alone. Set it here, with encoder.checkpoint=..., or with NAVLAB_R3M; null
# keeps a random initialisation (a warning says so).
# RGB only (in_channels 3); img_size: frames are resized to it (R3M uses 224; null: no resize);
# output: the 2048-d pooled ResNet-50 feature.
_target_: navlab.encoders.R3MEncoder
in_channels: 3
embedding_dim: 2048
checkpoint: ${oc.env:NAVLAB_R3M,null}
img_size: 224
normalize: true
