# Event files under <run_dir>/tensorboard/<figure>-<method>-<task>-s<seed> (the set tags; an
# untagged run: <task_name>-s<seed>), so `tensorboard --logdir outputs/...` names runs by them.
defaults:
  - csv
  - _self_
tensorboard:
  _target_: navlab.tracking.wandb.tensorboard_logger
  save_dir: ${paths.output_dir}
  tags: ${tags}
  task_name: ${task_name}
