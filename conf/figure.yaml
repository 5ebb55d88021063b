# navlab-figure: aggregate finished runs into figures, tables and a report.md.
# Compose: navlab-figure figure=quickstart runs=outputs/quickstart
defaults:
  - figure: quickstart
  - hydra: default
  - _self_

task_name: figure
runs: ???   # the directory holding the runs
out: null   # where the report goes; null: beside the runs
