# A campus session's images -> a play frame dataset for pretraining (navlab/campus/frames.py):
# (3, size, size) RGB frames, one episode per (sector, camera) of the sequence graph (per camera
# without one), rows in time order on the LiDAR clock, columns camera, stamp_ns, sector, episode,
# reward, terminal, truncated. Refuses a session whose ingest did not finish.
#   navlab-data data=campus_frames data.session=... data.name=run1
session: ${paths.data_dir}/campus/session
root: ${paths.data_dir}/campus/frames
name: session             # the dataset is root/<name>
size: 84
shard_size: 10000
overwrite: false          # replace root/<name> made from another session or settings
# Loading (navlab-pretrain): an observation is one RGB view (frame_stack 1), channels 3. Any play
# sampler works (objective=tcn, vep, ...); multi-view batches: objective.sampler
#   {_target_: navlab.campus.frames.MultiViewSampler, _partial_: true, cameras: null}
channels: 3
datamodule:
  _target_: datamodules.campus.CampusDataModule
  root: ${..root}
  games: ["${...name}"]      # the datasets (sessions) to train on
  frame_stack: 1
  batch_size: 32
  val_fraction: 0.1
  num_workers: 0
  seed: ${seed}
  sampler: ${objective.sampler}
  columns: ${oc.select:objective.columns,null}
