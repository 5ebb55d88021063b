# navlab-rl: PPO with a frozen pretrained encoder; writes metrics.csv and checkpoints/last.pt.
# Compose: navlab-rl env=atari env.game=Phoenix ppo=cpu encoder.artifact=path/to/encoder.pt
defaults:
  - env: atari
  - ppo: cpu
  - hydra: default
  - _self_

task_name: rl
encoder:
  artifact: ???   # an encoder.pt written by navlab-pretrain (navlab.encoders.save_encoder)
  device: cpu     # where the frozen encoder runs during collection
seed: 0
# Torch threads. One: a batch of num_envs frames gains little from more, and spare torch threads
# spin against the ALE threads when the cores are busy (2 cores, SpaceInvaders, 8 envs: 1 thread
# 980 steps/s idle, 820 with another process on a core; 2 threads 1040 idle, 140 busy).
threads: 1

paths:
  output_dir: ${hydra:runtime.output_dir}
