# navlab-pretrain: train an encoder on play data with one objective; writes encoder.pt.
# Compose: navlab-pretrain encoder=nature_cnn objective=tcn data=atari_play trainer=cpu logger=csv
defaults:
  - encoder: nature_cnn
  - objective: tcn
  - loss: null   # loss=triplet|contrastive|infonce|snn swaps the metric objectives' loss
  - data: atari_play
  - trainer: cpu
  - logger: csv
  - hydra: default
  - _self_
  - experiment: null

task_name: pretrain
# The dataset decides how many channels an observation has; every encoder takes that many.
encoder:
  in_channels: ${data.channels}
seed: 0
# Run tags: what a sweep's figure groups its runs by (navlab-figure figure=curves, group_by
# tags.method) and what the dashboards show: logger=wandb groups a sweep's runs by tags.figure
# (task_name when null) and tags each run figure:<..> method:<..> task:<..> seed:<..> (the
# non-null ones); logger=tensorboard names the run <figure>-<method>-<task>-s<seed>.
# Set them per sweep: navlab-pretrain -m tags.figure=fig3_2 tags.method=vep objective=vep seed=0,1
tags:
  figure: null   # the thesis figure or table the run belongs to, e.g. fig3_3
  method: null   # the method compared, e.g. vep, tcn, e2e
  task: null     # the game or city, e.g. Phoenix, manhattan
  seed: ${seed}
# null: a new run; true: continue the newest run of this task_name that has a last checkpoint;
# a path: continue that run directory; auto: this run directory (hydra.run.dir / a sweep job's
# dir) is skipped if it holds this run finished, continued if it has a checkpoint, else started
# (re-running a sweep).
resume: null

paths:
  data_dir: ${oc.env:NAVLAB_DATA_DIR,data}
  output_dir: ${hydra:runtime.output_dir}

optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-4
  betas: [0.5, 0.999]
# Linear decay of the learning rate to lr_final_factor * lr over the whole run (upstream VEP).
lr_final_factor: 0.0
# The newest checkpoint (last.ckpt) is what resume continues from.
checkpoint:
  every_n_train_steps: 200
threads: null  # torch threads; null = OMP_NUM_THREADS where set (joblib workers), else every core
# After training: a linear probe from the frozen embedding to the return, per game, fitted on the
# game's training episodes and scored (R^2) on its held-out episodes; PCA plots beside it.
# A game outside data.games is the transfer probe (thesis ch. 3: DemonAttack + SpaceInvaders
# serve Phoenix, AirRaid, Carnival, BeamRider): record its play data with navlab-data first.
probe:
  enabled: true
  games: null   # null: the training games; a list, any mix, e.g. [SpaceInvaders, Phoenix, AirRaid]
  test_fraction: 0.5   # a held-out game: share of its episodes scored (the rest fit the probe)
  root: null           # where the held-out games' play data lies; null: data.root
  max_frames: 10000
  gamma: 0.95
  truncate: true
  truncate_gap: 0
