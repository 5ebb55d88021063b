# MVP's masked-visual-pretraining ViT (Xiao et al. 2022; Radosavovic et al. 2022), rebuilt in
# PyTorch; nothing is downloaded.
# checkpoint: a local copy of one of MVP's released encoders (ir413/mvp model zoo, e.g.
# "vitb-mae-egosoup", mae_pretrain_egosoup_vit_base.pth: {"model": state dict} in timm's ViT
# layout). Set it here, with encoder.checkpoint=..., or with NAVLAB_MVP; null keeps a random
# initialisation (a warning says so).
# arch and embedding_dim go together: vits16 384 ("vits-mae-hoi", "vits-mae-in"), vitb16 768,
# vitl16 1024 (MVP's "vitl-256-mae-egosoup" also needs img_size: 256).
# RGB only (in_channels 3); frames are resized to img_size; output: the CLS token after the
# final LayerNorm.
_target_: navlab.encoders.ViTMAEEncoder
arch: vitb16
in_channels: 3
embedding_dim: 768
checkpoint: ${oc.env:NAVLAB_MVP,null}
img_size: 224
normalize: true
