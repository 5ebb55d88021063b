# @package _global_
# A few minutes on 2 CPU cores: small recordings of both training games, a fraction of an epoch.
defaults:
  - override /objective: tcn
data:
  frames_per_game: 6000
  num_envs: 4
  shard_size: 2000
trainer:
  max_steps: 150
  val_check_interval: 50
  log_every_n_steps: 10
checkpoint:
  every_n_train_steps: 50
