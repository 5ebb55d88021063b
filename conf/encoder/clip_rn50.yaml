# CLIP-RN50's image encoder (Radford et al. 2021), rebuilt in PyTorch; nothing is downloaded.
# checkpoint: a local copy of OpenAI's RN50.pt (the TorchScript archive openai/CLIP's clip.load
# fetches from openaipublic.azureedge.net/clip/models/.../RN50.pt), or a torch.save state dict of
# the CLIP model ("visual.*" keys) or of its image tower. Set it here, with
# encoder.checkpoint=..., or with NAVLAB_CLIP_RN50; null keeps CLIP's random initialisation
# (the "random CLIP" baseline; a warning says so).
# RGB only (in_channels 3); frames are resized to 224 inside the module; output: CLIP's 1024-d
# image embedding.
_target_: navlab.encoders.CLIPResNetEncoder
in_channels: 3
embedding_dim: 1024
checkpoint: ${oc.env:NAVLAB_CLIP_RN50,null}
normalize: true
