# Decoder-only fit (thesis: Random / TCN / CLIP encoders): the encoder stays frozen (no gradients,
# eval mode, batch-norm statistics fixed) and only a BEV decoder learns eq. 2.1 on its embedding.
name: bev_decoder
train: true
freeze_encoder: true
sampler:
  _target_: navlab.samplers.UniformSampler
  _partial_: true
columns:
  target: [bev, anchor]
criterion:
  _target_: navlab.pretrain.ReconstructionCriterion
  decoder:
    _target_: navlab.encoders.BEVDecoder
    embedding_dim: ${encoder.embedding_dim}
    bev_size: ${data.bev_size}
