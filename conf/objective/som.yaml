# Self-supervised occupancy measure (Eysenbach et al. 2022): positive dt ~ Geometric(1 - gamma_som)
# frames ahead, negative from another episode or task.
name: som
train: true
sampler:
  _target_: navlab.samplers.SOMSampler
  _partial_: true
  gamma_som: 0.1
criterion:
  _target_: navlab.pretrain.TripletCriterion
  loss: triplet
  margin: 1.0
  distance: euclidean
