# The thesis's perception model (eq. 2.4, L_CR = L_R + beta * L_InfoNCE): TCN triplets (positive
# within d_thresh frames of the anchor, negative farther on the same side, in the episode), and the
# anchor's BEV reconstructed from its embedding. Data: data=fpv_bev (or carla_fpv_bev).
name: bev_cr
train: true
sampler:
  _target_: navlab.samplers.TCNSampler
  _partial_: true
  pos_distance: 12          # d_thresh, in frames
columns:                    # batch key: [dataset column, sampler frame key]
  target: [bev, anchor]
criterion:
  _target_: navlab.pretrain.BEVContrastiveCriterion
  # L_R + beta L_InfoNCE. The thesis gives no value; 0.1 measured best of {0, 0.1, 1} on held-out
  # IoU (NatureCNN, 300 steps, lr 1e-3, 3000 frames: 0.139, 0.290, 0.225; random + decoder 0.243).
  beta: 0.1
  temperature: 0.1
  decoder:
    _target_: navlab.encoders.BEVDecoder
    embedding_dim: ${encoder.embedding_dim}
    bev_size: ${data.bev_size}
