# Play data recorded from ALE games: one sharded dataset per game under root/<Game>.
root: ${paths.data_dir}/atari_play
games: [DemonAttack, SpaceInvaders]
# Recording (navlab-data)
frames_per_game: 100000
agent: sticky_fire   # random | sticky_fire | policy
# agent=policy: a navlab-rl run directory (config.yaml + checkpoints/last.pt, frozen encoder) that
# plays, sampling its policy, with a uniform random action with probability policy_epsilon.
policy: null
policy_epsilon: 0.05
num_envs: 8
shard_size: 10000
sticky_action_prob: 0.0
# Loading (navlab-pretrain): observations are stacks of frame_stack grey frames.
channels: ${.datamodule.frame_stack}
datamodule:
  _target_: datamodules.atari_play.AtariPlayDataModule
  root: ${..root}
  games: ${..games}
  frame_stack: 1
  batch_size: 32
  val_fraction: 0.1
  num_workers: 0   # the data path costs ~2% of a CPU step (make bench); workers only add memory
  seed: ${seed}
  sampler: ${objective.sampler}
