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
learn: true   # false: no update, the policy layer at zero: the uniform random policy (a floor)
# Iterations between checkpoints: 25 x 128 = 3200 agent steps per env (8 envs) between the
# game restarts below, longer than nearly every game: measured with random actions, Phoenix
# games last a median 945 steps (90th percentile 2470; 1 in 69 over 3200), Pong ones at most
# 1450. So a checkpoint costs about the 8 games in flight there; this preset has one, at 25.
checkpoint_every: 25
# true: right after each checkpoint every env starts a new game, seeded from (seed, iteration),
# exactly as a resume must (ale-py cannot save emulator state), so a run killed and resumed
# equals the uninterrupted run (same weights, optimiser and metrics.csv but wall_s, train/fps).
# The cost: each env's game in flight at a checkpoint is cut (its steps still train, with a
# bootstrapped value; it is not counted in train/episodes), and a game longer than
# checkpoint_every * steps_per_env agent steps can never finish. false: games run across
# checkpoints; a resumed run is still deterministic, but not identical to an uninterrupted one.
restart_games_at_checkpoint: true
# single: this process steps all env.num_envs envs. multi_sync: TorchRL's MultiSyncCollector,
# collector_workers processes that each step env.num_envs / collector_workers envs of their own
# (each restart seeds the workers' envs and action sampling, so resumes are exact there too).
# ray: TorchRL's RayCollector, the same split over collector_workers Ray actors of one CPU each
# (pip install 'navlab[ray]'), on a local Ray instance or on the cluster at ray_address ("auto",
# "ray://head:10001"); restarts reseed the actors as multi_sync does.
# On 2 busy cores (Pong, 8 envs, 12 iterations) single ran 1160 steps/s, multi_sync 580.
collector: single
collector_workers: 2
ray_address: null
# Deterministic evaluation on a second env, its games seeded from (seed, iteration): after
# every eval_every env steps and after the last iteration; 0 turns it off. Here 4 evaluations
# of 8 games; one stops after eval_max_steps batched steps (8 envs: 20,000 env steps, about
# 20 s) and logs the games done.
eval_every: 12800
eval_episodes: 8
eval_max_steps: 2500
