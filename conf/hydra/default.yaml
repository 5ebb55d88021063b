# Output layout: outputs/<task>/<time> for a run, outputs/<task>/multirun/<time>/<num>_<overrides>
# for each job of a sweep.
run:
  dir: outputs/${task_name}/${now:%Y-%m-%d_%H-%M-%S}
sweep:
  dir: outputs/${task_name}/multirun/${now:%Y-%m-%d_%H-%M-%S}
  subdir: ${hydra.job.num}_${hydra.job.override_dirname}
job:
  chdir: false
  config:
    override_dirname:
      kv_sep: "="
      item_sep: ","
      exclude_keys: [resume, trainer.accelerator, hydra.verbose]
