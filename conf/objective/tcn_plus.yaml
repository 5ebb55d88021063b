# TCN+ (thesis Fig. 3.7b): TCN triplets drawn with VEP's batch structure (b_t tasks per group).
defaults:
  - tcn
  - _self_
name: tcn_plus
sampler:
  _target_: navlab.samplers.TCNPlusSampler
  b_t: 2
  b_g: null
