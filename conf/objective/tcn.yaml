# Time-contrastive network (Sermanet et al. 2018): positive within +-pos_distance frames of the anchor,
# negative farther on the same side, inside the episode.
name: tcn
train: true
sampler:
  _target_: navlab.samplers.TCNSampler
  _partial_: true
  pos_distance: 12
criterion:
  _target_: navlab.pretrain.TripletCriterion
  loss: triplet
  margin: 1.0
  distance: euclidean
