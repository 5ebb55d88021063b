# navlab-rl: PPO on a pretrained encoder's frozen embeddings, or the end-to-end baseline; writes
# metrics.csv and checkpoints/last.pt.
# Compose: navlab-rl env=atari env.game=Phoenix ppo=cpu encoder.artifact=path/to/encoder.pt
#          navlab-rl env=atari env.game=Phoenix ppo=cpu encoder=e2e
defaults:
  - env: atari
  - ppo: cpu
  # encoder=frozen (the default): the policy reads the frozen embeddings of encoder.artifact.
  # encoder=e2e: the end-to-end baseline (thesis Fig. 3.6): encoder.arch, randomly
  # initialised, embeds each observation and trains with the policy and value heads.
  # Neither name is a file: conf/encoder/ holds navlab-pretrain's architectures, so
  # navlab-pretrain refuses encoder=frozen|e2e, and navlab-rl refuses every other name.
  - optional encoder: frozen
  - encoder@encoder.arch: nature_cnn   # encoder=e2e's architecture
  # ASC/TSC (thesis eqs. 2.7-2.8) on the frozen embeddings: none | asc | tsc | asc_tsc
  - robustness: none
  # metrics.csv is always written; logger=tensorboard|wandb (conf/logger/, as navlab-pretrain's)
  # also sends its rows to the dashboards, at step frames. logger=csv adds nothing here.
  - logger: csv
  - hydra: default
  - _self_

task_name: rl
encoder:
  artifact: ???   # encoder=frozen: an encoder.pt written by navlab-pretrain (save_encoder)
  device: cpu     # encoder=frozen: where the frozen encoder runs during collection
  arch:
    in_channels: ${env.channels}
seed: 0
# Run tags: what a sweep's figure groups its runs by (navlab-figure figure=curves, group_by
# tags.method); recorded in config.yaml and manifest.json. logger=wandb groups a sweep's runs by
# tags.figure (task_name when null) and tags each run figure:<..> method:<..> task:<..> seed:<..>;
# logger=tensorboard names the run <figure>-<method>-<task>-s<seed> (conf/pretrain.yaml).
# Set them per sweep: navlab-rl -m tags.figure=fig3_3 tags.method=vep tags.task=Phoenix seed=0,1
tags:
  figure: null   # the thesis figure or table the run belongs to, e.g. fig3_3
  method: null   # the method compared, e.g. vep, tcn, e2e
  task: null     # the game or city, e.g. Phoenix, manhattan
  seed: ${seed}
# false: a new run; true: continue the newest run of this task_name that has a checkpoint; a
# path: continue that run directory; auto: this run directory (hydra.run.dir / a sweep job's
# dir) is skipped if it holds this run finished, continued if it has a checkpoint, else started
# (re-running a sweep). Repeat the run's own settings (they are checked). With
# ppo.restart_games_at_checkpoint (the default) it ends as the uninterrupted run would have.
resume: false
# Torch threads. One: a batch of num_envs frames gains little from more, and spare torch threads
# spin against the ALE threads when the cores are busy (2 cores, SpaceInvaders, 8 envs: 1 thread
# 980 steps/s idle, 820 with another process on a core; 2 threads 1040 idle, 140 busy).
threads: 1

paths:
  data_dir: ${oc.env:NAVLAB_DATA_DIR,data}
  output_dir: ${hydra:runtime.output_dir}
  # The official StreetLearn downloads (manhattan/, pittsburgh/) that conf/env/city/*.yaml cut.
  streetlearn_dir: ${oc.env:NAVLAB_STREETLEARN_DIR,streetlearn}
