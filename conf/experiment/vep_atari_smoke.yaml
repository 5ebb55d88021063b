# @package _global_
# VEP on recorded DemonAttack + SpaceInvaders play data, one epoch (minutes on 2 CPU cores for a
# few tens of thousands of frames per game); the value probe at the end scores held-out episodes.
defaults:
  - override /objective: vep
trainer:
  val_check_interval: 250      # optimizer steps, across epochs (any dataset size)
  check_val_every_n_epoch: null
  log_every_n_steps: 25
checkpoint:
  every_n_train_steps: 250
