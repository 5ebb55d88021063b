# navlab/PointNav-v0 (navlab/envs/pointnav/env.py): point-goal navigation in the procedural town of
# the BEV world model (thesis ch. 2, Policy Learning): the differential-drive robot sees its 84x84
# FPV and the goal in its own frame, one step per 15 Hz camera frame over 50 Hz control, and earns
# 1 / N per route waypoint reached (a full route: 1); a collision or the goal ends the episode.
#   navlab-rl env=pointnav encoder.artifact=path/to/encoder.pt
game: navlab/PointNav-v0
num_envs: 8
frame_stack: 1
channels: 3   # encoder input channels: 3 x frame_stack (RGB views)
# The policy reads the current embedding z_t concatenated with the goal vector (thesis: "the
# current embedding of the observation z_t concatenated with the directional vector").
embedding_stack: 1
extra_keys: [goal]
head_hidden: 0   # the thesis's 1-layer policy
episodic_life: false
reward_clipping: false
kwargs:   # PointNavEnv arguments
  town_seeds: [0, 1, 2, 3, 4, 5, 6, 7]   # conf/data/fpv_bev.yaml's train towns (heldout: [100, 101])
  town:                 # make_town arguments; keep them the play data's (conf/data/fpv_bev.yaml)
    size: [8, 8]
    tile_m: 20.0
  fpv_size: 84
  # discrete: Discrete(6) (throttle, steer) pairs (stop, forward, forward-left, forward-right,
  # turn left, turn right). continuous: Box(-1, 1, (2,)) (throttle, steer), the thesis's
  # actions; it needs a continuous-action PPO.
  actions: discrete
  max_steps: 900              # camera steps (60 s); the longest route, 60 m, takes 40 s at 1.5 m/s
  waypoint_spacing_m: 4.0
  waypoint_radius_m: 2.0
  min_route_tiles: 2          # a route's tiles, start and goal included, drawn uniformly
  max_route_tiles: 4
  # What the goal vector points at: next_waypoint, the thesis's "directional vector pointing
  # towards the waypoint", or route_end (the bare point goal).
  goal_target: next_waypoint
  # Non-player vehicles in the right-hand lanes (yield to the robot; hitting one ends the episode)
  traffic_vehicles: 0
  traffic_speed_mps: 5.0
