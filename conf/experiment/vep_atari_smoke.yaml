# @package _global_
# VEP on recorded DemonAttack + SpaceInvaders play data for half an epoch (upstream stopped VEP
# early too; minutes on 2 CPU cores for 100k frames per game); the value probe at the end scores
# held-out episodes. Measured on 100k sticky-fire frames per game, SpaceInvaders held-out probe
# R^2 (two probe draws): 0.124 / 0.116 after half an epoch, 0.117 after a whole one; the random
# encoder 0.120 / 0.112.
defaults:
  - override /objective: vep
trainer:
  max_epochs: 0.5
  val_check_interval: 250      # optimizer steps, across epochs (any dataset size)
  check_val_every_n_epoch: null
  log_every_n_steps: 25
checkpoint:
  every_n_train_steps: 250
