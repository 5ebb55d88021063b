# navlab/BeoGym-v0 (navlab/envs/beogym/env.py): point-goal navigation in the Gaussian-splat sectors of
# a campus session (thesis ch. 5, Algorithm 2): a random start on a free cell of a random sector, a
# terrain-following differential-drive robot (height from the elevation map, roll and pitch from its
# slope, collisions from the occupancy map), the next sector loaded through the sequence graph when
# the robot leaves the current one, and the FPV rendered from the current sector's splat. Reward:
# progress toward the goal (1 for the whole way) + 1 at the goal; a collision ends the episode.
# The session needs sequence_graph.json with each sector's maps (navlab-data data=campus_sectors)
# and splat (navlab-data data=beogym_sectors).
#   navlab-rl env=beogym env.kwargs.scene=path/to/session encoder.artifact=path/to/encoder.pt
game: navlab/BeoGym-v0
num_envs: 8
frame_stack: 1
channels: 3   # encoder input channels: 3 x frame_stack (RGB views)
embedding_stack: 1
extra_keys: [goal]
head_hidden: 0   # the thesis's 1-layer policy, as env=pointnav
episodic_life: false
reward_clipping: false
kwargs:   # BeoGymEnv arguments
  scene: ${paths.data_dir}/campus/session
  # 84: the 84 x 84 navigation frame (thesis 5.3); [1280, 720]: the Fig. 5.1 benchmark frame
  fpv_size: 84
  hfov_deg: 90.0
  camera_height_m: 1.0
  # discrete: Discrete(6) (throttle, steer) pairs as env=pointnav; continuous: Box(-1, 1, (2,))
  actions: discrete
  max_steps: 300            # camera steps (20 s at 15 Hz); 15 m takes 7.5 s at 2 m/s
  goal_distance_m: [3.0, 15.0]
  goal_radius_m: 1.0
  success_bonus: 1.0
  backend: cpu              # navlab/envs/beogym/render.py BACKENDS (reference: slow, exact)
  background: [0.0, 0.0, 0.0]
  slope_window_m: 1.0
  prefetch: true            # load the current sector's neighbours in the background
