# FPV/BEV samples recorded in CARLA (navlab/envs/pointnav/carla_source.py), in the layout of
# data=fpv_bev: an ego actor driven kinematically along map waypoints (expert routes) and on
# random trajectories, one row per synchronous tick, with the RGB camera's FPV, a top-down
# semantic camera's BEV occupancy, pose (x, -y, -yaw of CARLA's), goal, action and road class.
# Needs the CARLA Python API (pip install carla==<server version>) and a running server.
# One dataset per split under root/<split>; a held-out split of other towns is an unseen town.
#   navlab-data data=carla_fpv_bev data.host=localhost data.port=2000 data.frames_per_split=20000
root: ${paths.data_dir}/carla_fpv_bev
host: localhost
port: 2000
timeout_s: 10.0
towns:                  # CARLA town names per split; the town column holds their number
  train: [Town01, Town02, Town03]
  heldout: [Town05]
episodes_per_town: 5    # consecutive episodes in a town before the next one loads
frames_per_split: 20000
expert_fraction: 0.5    # share of episodes on expert routes; the rest are random trajectories
episode_s: 30.0         # a random trajectory's length (it ends sooner off the lanes)
fps: 15.0               # synchronous ticks (rows) per second
ego_blueprint: walker.pedestrian.0001  # about the size of the thesis's differential-drive robot
fpv_size: 84
fov_deg: 90.0
camera_height_m: 1.0
bev_size: 64
bev_metres: 32.0        # the BEV's side in metres
bev_fov_deg: 90.0       # the top-down camera's field of view; it sits bev_metres / 2 / tan(fov / 2) up
weather: true           # randomise carla.WeatherParameters per episode (false: the server's)
traffic:                # per town, under a Traffic Manager seeded with the run's seed
  vehicles: 30
  walkers: 20
tm_port: 8000
shard_size: 10000
# Loading (navlab-pretrain): the same datamodule as data=fpv_bev reads the CARLA recordings.
channels: 3
datamodule:
  _target_: datamodules.fpv_bev.FPVBEVDataModule
  root: ${..root}
  games: [train]            # the splits to train on (keys of data.towns)
  frame_stack: 1
  batch_size: 32
  val_fraction: 0.1
  num_workers: 0
  seed: ${seed}
  sampler: ${objective.sampler}
  # Per-frame columns the objective reads (its `columns` node), e.g. target: [bev, anchor].
  columns: ${oc.select:objective.columns,null}
# After pretraining (probe.enabled): the per-class table of thesis Fig. 2.5 on the held-out towns
# (bev_probe.md/.json: accuracy by nearest anchor, by the reconstruction's nearest class prototype
# or the classifier head, and the reconstruction's IoU/MSE/CE), and anchors.pt, the labelled ASC
# anchors (eq. 2.7) for navlab-rl robustness=asc|asc_tsc.
bev_probe:
  split: heldout
  train_split: train
  max_frames: 2000
  anchor_pool: 20000       # training frames the anchors are drawn from
  anchors_per_class: 240   # the thesis: 1439 anchors over six classes
