# CSV metrics are always written (metrics.csv under the run dir); other loggers add to it.
csv:
  _target_: navlab.tracking.ResumableCSVLogger
  save_dir: ${paths.output_dir}
  name: csv
  version: ""
