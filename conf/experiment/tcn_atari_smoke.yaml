# @package _global_
# A few minutes on 2 CPU cores: TCN on small recordings of both training games (make demo).
defaults:
  - override /objective: tcn
trainer:
  max_steps: 150
  val_check_interval: 50
  log_every_n_steps: 10
checkpoint:
  every_n_train_steps: 50
