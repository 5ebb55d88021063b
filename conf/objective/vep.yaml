# Value Explicit Pretraining (thesis ch. 3, Algorithm 1): anchors of every task drawn at one
# sampled return value g, positives within d_thresh frames after them, negatives farther. The
# value groups are the classes of the contrastive loss (eq. 3.4's cross-task terms).
name: vep
train: true
sampler:
  _target_: navlab.samplers.VEPSampler
  _partial_: true
  gamma: 0.95
  b_t: 2              # tasks per value draw; the batch holds batch_size / b_t value groups
  b_g: null           # null: as many value groups as the batch size allows
  v_thresh: 0.05
  d_thresh: 4
  positive_window: distance   # upstream: value (the window ends where the value passes V + v_thresh)
  truncate: true              # thesis: G restarts at the closest rewarded frame
  truncate_gap: 0
  clip_negative: true
  binarize: true
  normalize: task
criterion:
  _target_: navlab.pretrain.TripletCriterion
  loss: contrastive   # upstream default (pos margin 0, neg margin 1); loss=triplet for eq. 3.1
  margin: 1.0
  distance: euclidean
