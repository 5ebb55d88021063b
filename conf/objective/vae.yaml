# VAE baseline (eq. 2.2, L_ELBO = L_R + beta * KL): uniform single frames, the encoder's embedding
# -> linear mu / logvar heads -> z (upstream latent 32) -> BEV decoder.
name: vae
train: true
sampler:
  _target_: navlab.samplers.UniformSampler
  _partial_: true
columns:
  target: [bev, anchor]
criterion:
  _target_: navlab.pretrain.VAECriterion
  embedding_dim: ${encoder.embedding_dim}
  latent_dim: 32
  bev_size: ${data.bev_size}
  beta: 1.0
