# The public DQN-Replay / D4RL-Atari layout ($store$_<array>_ckpt.<i>.gz per checkpoint), imported
# into the same play format the recorder writes, under root/<Game>. Pretraining reads it like
# recorded play data.
#   navlab-data data=dqn_replay data.source=/datasets/dqn_replay/SpaceInvaders/1 data.games=[SpaceInvaders]
defaults:
  - atari_play
  - _self_
source: ???
checkpoints: null   # null: every checkpoint found; or a list, e.g. [0, 1]
