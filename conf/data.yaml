# navlab-data: build a dataset on disk (recorded play data, imports).
# Compose: navlab-data data=atari_play data.games=[DemonAttack,SpaceInvaders] data.frames_per_game=N
defaults:
  - _self_
  - data: atari_play
  - labeller: colour_height   # data=campus_labels: conf/labeller/
  - hydra: default

task_name: data
seed: 0
paths:
  data_dir: ${oc.env:NAVLAB_DATA_DIR,data}
  output_dir: ${hydra:runtime.output_dir}
  # The official StreetLearn downloads (manhattan/, pittsburgh/) that conf/env/city/*.yaml cut.
  streetlearn_dir: ${oc.env:NAVLAB_STREETLEARN_DIR,streetlearn}
# Torch threads (null = every core). Only agent=policy runs torch here, between ALE steps; more
# threads spin against ALE's (2 cores, 2 envs, NatureCNN, 300 frames: 1.4 s with 1, 7-14 s with 2).
threads: 1
# auto: skip this build when its run directory holds a finished one of the same settings whose
# datasets are still there (a re-run sweep); null: always build.
resume: null
