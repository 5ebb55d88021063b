# Upstream (RLlib) PPO for Atari on frozen embeddings (upstream-facts: clip 0.1, entropy 0.01,
# gamma 0.95, lr 1e-4, vf_clip 10, train batch 20000, minibatch 2000, 10 SGD iterations, 25M).
total_frames: 25000000
frames_per_batch: 20000
minibatch_size: 2000
epochs: 10
lr: 1.0e-4
gamma: 0.95
gae_lambda: 0.95          # not in the upstream facts; RLlib's tuned Atari PPO value
clip_epsilon: 0.1
entropy_coeff: 0.01
critic_coeff: 1.0         # RLlib's default vf_loss_coeff
vf_clip: 10.0
max_grad_norm: 0.5
normalize_advantage: true
learn: true   # false: no update, the policy layer at zero: the uniform random policy (a floor)
# 11 x 2500 = 27,500 agent steps per env (8 envs) between checkpoints, more than the 27,000
# steps of the 108,000-frame cap: every game can finish; only the one each env has in flight
# at a checkpoint is cut (restart_games_at_checkpoint: see conf/ppo/cpu.yaml).
checkpoint_every: 11
restart_games_at_checkpoint: true
collector: single
collector_workers: 2
ray_address: null
# Not in the upstream facts: 50 evaluations of 10 games over the run. 27,000 steps are one
# whole game at the 108,000-frame cap (frame skip 4).
eval_every: 500000
eval_episodes: 10
eval_max_steps: 27000
