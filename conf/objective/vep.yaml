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
  # Thesis text: the standard triplet loss (eq. 3.1), here over every anchor/positive/negative
  # pairing inside a value group, i.e. with eq. 3.4's cross-task terms. loss=contrastive is the
  # upstream code's default (pos margin 0, neg margin 1). Measured (100k sticky-fire frames per
  # game, half an epoch, held-out SpaceInvaders probe R^2): triplet 0.124 / 0.116 (two probe
  # draws) vs the random encoder's 0.120 / 0.112; contrastive, a whole epoch: 0.074 / 0.076.
  loss: triplet
  margin: 1.0
  distance: euclidean
