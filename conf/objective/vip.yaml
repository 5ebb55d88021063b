# Value-Implicit Pretraining (Ma et al. 2023): start, goal and a (t, t+1) pair per sub-trajectory.
name: vip
train: true
sampler:
  _target_: navlab.samplers.VIPSampler
  _partial_: true
criterion:
  _target_: navlab.pretrain.VIPCriterion
  gamma: 0.98   # the paper; upstream thesis code used 0.01
  eps: 1.0e-8
