# The thesis's classifier baseline: the encoder (ResNet-50 there) trained end to end with a linear
# 6-way head on the road-layout class (navlab/envs/pointnav/town.py ROAD_CLASSES).
name: bev_classifier
train: true
sampler:
  _target_: navlab.samplers.UniformSampler
  _partial_: true
columns:
  label: [road_class, anchor]
criterion:
  _target_: navlab.pretrain.BEVClassifierCriterion
  embedding_dim: ${encoder.embedding_dim}
  num_classes: 6
