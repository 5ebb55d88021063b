# @package _global_
# The quickstart's pretraining (navlab-quickstart, make demo): one epoch over the recorded play
# data of both training games with whichever objective= is given (about a minute and a half on
# 2 CPU cores for 2 x 30k frames).
trainer:
  val_check_interval: 250      # optimizer steps, across epochs (any dataset size)
  check_val_every_n_epoch: null
  log_every_n_steps: 25
checkpoint:
  every_n_train_steps: 250
