# Offline unless WANDB_API_KEY is set (mode: auto); sync later with `wandb sync <run_dir>/wandb`.
# The runs of a sweep share the group tags.figure (task_name when null) and carry the set tags
# as figure:<..> method:<..> task:<..> seed:<..>; the run name is <figure>-<method>-<task>-s<seed>.
defaults:
  - csv
  - _self_
wandb:
  _target_: navlab.tracking.wandb_logger
  project: navlab
  save_dir: ${paths.output_dir}
  name: null   # null: from the tags (navlab.tracking.wandb.run_name)
  tags: ${tags}
  task_name: ${task_name}
  mode: auto
