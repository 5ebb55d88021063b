# The memory model of the BEV world model (thesis eqs. 2.5-2.6): an MDN-LSTM that predicts the
# next frame's embedding from the embeddings and actions so far, trained on a frozen encoder's
# embedded sequences. Writes memory.pt (for robustness=tsc|asc_tsc in navlab-rl).
#   navlab-pretrain objective=mdn_rnn data=embedded_sequences data.encoder_artifact=.../encoder.pt
# Upstream sizes: latent 32 + 2-d action, LSTM 256, 1 layer, 5 Gaussians.
name: mdn_rnn
train: true
memory:
  _target_: navlab.encoders.MDNRNN
  latent_dim: null   # null: the frozen encoder's embedding size
  action_dim: 2      # (v, omega) of the fpv_bev recordings
  hidden_dim: 256
  num_layers: 1
  num_gaussians: 5
