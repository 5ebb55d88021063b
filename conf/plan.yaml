# navlab-plan: point-goal navigation by planning (thesis ch. 2, Planning; Fig. 2.8's success rates):
# A* over the robot-centred BEV, the perception model's reconstruction from the FPV
# (bev=reconstruction: encoder.artifact + its decoder.pt) or the true BEV (bev=ground_truth, the
# planner's upper bound), in navlab/PointNav-v0 (env=pointnav's kwargs). Writes metrics.json.
# Compose: navlab-plan encoder.artifact=outputs/pretrain/<run>/encoder.pt
#          navlab-plan bev=ground_truth env.kwargs.town_seeds=[100,101]
defaults:
  - env: pointnav
  - hydra: default
  - _self_

task_name: plan
seed: 0
episodes: 20        # episode e resets with seed + e
bev: reconstruction # reconstruction | ground_truth
encoder:
  artifact: ???     # bev=reconstruction: an encoder.pt written by navlab-pretrain
  # The BEV head beside it (objective=bev_cr | vae | bev_decoder write decoder.pt); null: the
  # decoder.pt in the artifact's directory.
  decoder: null
planner:            # PlannerSettings (navlab/envs/pointnav/navigate.py)
  bev_size: 64      # the BEV's cells and metres: the decoder's output, as data=fpv_bev recorded it
  bev_metres: 32.0
  inflate_m: 0.3    # the robot's footprint radius
  horizon_m: 12.0   # local goal: the farthest remaining route waypoint this close
  lookahead_cells: 6
  speed: 1.5
  heading_gain: 2.0
  threshold: 0.5    # bev=reconstruction: occupancy probability above which a cell is blocked
threads: 1
paths:
  data_dir: ${oc.env:NAVLAB_DATA_DIR,data}
  output_dir: ${hydra:runtime.output_dir}
