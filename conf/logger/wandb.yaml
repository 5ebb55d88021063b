# Offline unless WANDB_API_KEY is set (mode: auto); sync later with `wandb sync <run_dir>/wandb`.
defaults:
  - csv
  - _self_
wandb:
  _target_: navlab.tracking.wandb_logger
  project: navlab
  save_dir: ${paths.output_dir}
  name: ${task_name}
  mode: auto
