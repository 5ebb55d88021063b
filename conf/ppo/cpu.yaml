# Small PPO that shows progress within minutes on a laptop CPU (navlab.rl.ppo.PPOConfig).
total_frames: 51200       # rounded up to whole batches
frames_per_batch: 1024    # a multiple of env.num_envs
minibatch_size: 256       # divides frames_per_batch
epochs: 4
lr: 2.5e-4
gamma: 0.99
gae_lambda: 0.95
clip_epsilon: 0.1
entropy_coeff: 0.01
critic_coeff: 0.5
vf_clip: null
max_grad_norm: 0.5
normalize_advantage: true
checkpoint_every: 10      # iterations
# Deterministic evaluation on a second env (another seed): after every eval_every env steps
# and after the last iteration; 0 turns it off. Here 4 evaluations of 8 games; one stops after
# eval_max_steps batched steps (8 envs: 20,000 env steps, about 20 s) and logs the games done.
eval_every: 12800
eval_episodes: 8
eval_max_steps: 2500
