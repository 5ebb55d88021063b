# FPV/BEV samples from the procedural town of the BEV world model (navlab/envs/pointnav): a
# differential-drive robot drives expert routes and random trajectories; one row per 15 Hz camera
# frame (50 Hz control) with the FPV image, the robot-centred BEV occupancy, pose, goal
# displacement/orientation, action and road-layout class. One dataset per split under root/<split>;
# the towns of a split are seeds, so a held-out split of other seeds is an unseen town.
#   navlab-data data=fpv_bev data.frames_per_split=20000
root: ${paths.data_dir}/fpv_bev
towns:
  train: [0, 1, 2, 3, 4, 5, 6, 7]
  heldout: [100, 101]
# Every split but train must be an unseen town: no (2r+1)^2 window of road tiles (r = unseen_radius)
# of its towns occurs in a training town (navlab-data refuses it otherwise).
unseen_radius: 1
frames_per_split: 20000
expert_fraction: 0.5   # share of episodes on expert routes; the rest are random trajectories
fpv_size: 84
bev_size: 64
bev_metres: 32.0       # the BEV's side in metres
episode_s: 30.0       # a random trajectory's length (it ends sooner at a collision)
town:                 # make_town arguments (navlab/envs/pointnav/town.py)
  size: [8, 8]        # tiles east-west, north-south
  tile_m: 20.0
# Non-player traffic (thesis 2.3.2.1; navlab/envs/pointnav/traffic.py): vehicles driving random
# routes in the right-hand lanes, shown in the FPV and marked occupied in the BEV. They yield to
# the robot, which ignores them: running into one ends its episode. Off by default (0: the data
# of before).
traffic:
  vehicles: 0
  speed_mps: 5.0
shard_size: 10000
# Loading (navlab-pretrain): an observation is one RGB FPV view (frame_stack 1), channels 3.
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
