# @package _global_
# make demo: one epoch of TCN over the recorded play data of both training games
# (about two minutes on 2 CPU cores for 2 x 30k frames).
defaults:
  - override /objective: tcn
trainer:
  val_check_interval: 250      # optimizer steps, across epochs (any dataset size)
  check_val_every_n_epoch: null
  log_every_n_steps: 25
checkpoint:
  every_n_train_steps: 250
