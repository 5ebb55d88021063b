# navlab-data: build a dataset on disk (recorded play data, imports).
# Compose: navlab-data data=atari_play data.games=[DemonAttack,SpaceInvaders] data.frames_per_game=N
defaults:
  - _self_
  - data: atari_play
  - hydra: default

task_name: data
seed: 0
paths:
  data_dir: ${oc.env:NAVLAB_DATA_DIR,data}
  output_dir: ${hydra:runtime.output_dir}
threads: null  # torch threads; null = every core
