# torchvision ResNet-18, built with weights=None (never downloads).
# weights_path: a local torchvision ImageNet state dict (.pth); null keeps the random init.
# in_channels != 3 replaces conv1 (pretrained RGB filters averaged, see ResNetEncoder).
_target_: navlab.encoders.ResNetEncoder
depth: 18
in_channels: 3
embedding_dim: 512
weights_path: null
normalize: true
