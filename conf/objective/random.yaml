# Randomly initialised, frozen encoder: the baseline every objective must beat. No training steps;
# the artifact is written from the seeded initialisation.
defaults:
  - tcn
  - _self_
name: random
train: false
