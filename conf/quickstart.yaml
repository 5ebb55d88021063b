# navlab-quickstart (make demo): record play data of the two pretraining games, pretrain one
# encoder per objective on it, train frozen-encoder PPO on a game none of them saw, and write
# <out>/report.md with a reward-vs-frames figure and a table. Each stage is a navlab command,
# printed before it runs; a re-run keeps finished stages and resumes unfinished ones.
# Compose: navlab-quickstart encoders=[vep,random] rl_game=AirRaid out=outputs/qs2
defaults:
  - hydra: default
  - _self_

task_name: quickstart
out: outputs/quickstart
seed: 0
games: [DemonAttack, SpaceInvaders]   # pretraining games (thesis: the two training games)
frames_per_game: 30000
encoders: [vep, tcn, random]          # objective= of each pretraining run
rl_game: Phoenix                      # a held-out game (thesis test games: Phoenix, AirRaid, ...)
# Extra overrides per stage, appended to its command.
data: [data.shard_size=5000]
pretrain: [experiment=atari_quickstart]
rl: [ppo.total_frames=102400, ppo.eval_every=25600]

hydra:
  run:
    dir: ${out}
  output_subdir: null
