# VC-1's MAE ViT (Majumdar et al. 2023), rebuilt in PyTorch; nothing is downloaded.
# checkpoint: a local copy of vc1_vitb.pth or vc1_vitl.pth (facebookresearch/eai-vc vc_models
# fetches them from dl.fbaipublicfiles.com/eai-vc/: {"model": state dict} in timm's ViT layout;
# MAE decoder keys are ignored). Set it here, with encoder.checkpoint=..., or with NAVLAB_VC1;
# null keeps a random initialisation (a warning says so).
# arch and embedding_dim go together: vitb16 768 (VC-1 Base), vitl16 1024 (VC-1 Large: also set
# encoder.arch=vitl16 encoder.embedding_dim=1024).
# RGB only (in_channels 3); frames are resized to img_size (224); output: the CLS token after
# the final LayerNorm (VC-1's use_cls feature).
_target_: navlab.encoders.ViTMAEEncoder
arch: vitb16
in_channels: 3
embedding_dim: 768
checkpoint: ${oc.env:NAVLAB_VC1,null}
img_size: 224
normalize: true
