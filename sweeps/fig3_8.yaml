# Thesis Fig. 3.8: the quality of play data. VEP pretrained on six play datasets of the planner
# (conf/data/streetlearn_play.yaml's knobs), then frozen-encoder PPO in four cities; per city the
# final reward of each dataset's encoder, mean over seeds with a 95% interval (the table
# fig3_8/rl/curves.md; the figure draws the curves the bars end). The datasets:
#   steps_lt400, steps_500_800, steps_1000_1400: 2 cities, episodes of 1-400, 500-800 or
#     1000-1400 steps (data.episode_steps), each earning 12-15 of the 15 reward points;
#   completion_10: 2 cities, episodes planned for 10% of the task (data.completion=[0.1,0.1]);
#   cities_3, cities_4: 3 or 4 cities, episodes of any length.
# Each dataset is its own play stage (its own data.root) and pretraining stage; PPO reads them
# by name (pretrain/<dataset>/vep-s<seed>).
# scale=cpu: offline synthetic cities (made by the first stage), PPO in a training city and an
# unseen one; scale=thesis: the official download (paths.streetlearn_dir or
# NAVLAB_STREETLEARN_DIR) and the figure's cities, Wall Street, Union Square, Allegheny, South Shore.
#   navlab-sweep fig3_8 [scale=thesis] ['seeds=[0,1,2]'] [-- hydra/launcher=joblib]
figure: fig3_8
out: outputs/sweeps/${figure}
scale: cpu
seeds: [0, 1]
methods: [steps_lt400, steps_500_800, steps_1000_1400, completion_10, cities_3, cities_4]
cities: [synthetic_0, synthetic_4]   # PPO's
cities_2: [synthetic_0, synthetic_1]
cities_3: [synthetic_0, synthetic_1, synthetic_2]
cities_4: [synthetic_0, synthetic_1, synthetic_2, synthetic_3]
play_root: ${out}/data/play
stages:
  cities:
    command: navlab-data
    params: {data.seed: [0, 1, 2, 3, 4]}
    subdir: city\${data.seed}
    overrides:
      - data=synthetic_city
      - resume=auto
      - paths.data_dir=${out}/data
  play/steps_lt400:
    command: navlab-data
    overrides:
      - data=streetlearn_play
      - resume=auto
      - data.cities: ${cities_2}
      - data.episode_steps=[1,400]
      - data.root=${play_root}/steps_lt400
      - paths.data_dir=${out}/data
  play/steps_500_800:
    command: navlab-data
    overrides:
      - data=streetlearn_play
      - resume=auto
      - data.cities: ${cities_2}
      - data.episode_steps=[500,800]
      - data.root=${play_root}/steps_500_800
      - paths.data_dir=${out}/data
  play/steps_1000_1400:
    command: navlab-data
    overrides:
      - data=streetlearn_play
      - resume=auto
      - data.cities: ${cities_2}
      - data.episode_steps=[1000,1400]
      - data.root=${play_root}/steps_1000_1400
      - paths.data_dir=${out}/data
  # On the synthetic cities (2026-12-15) this draws episodes of 1-13 steps that earn no reward
  # point, so pretrain/completion_10 fails (VEP: no usable frames) and the figure lists it.
  play/completion_10:
    command: navlab-data
    overrides:
      - data=streetlearn_play
      - resume=auto
      - data.cities: ${cities_2}
      - data.completion=[0.1,0.1]
      - data.root=${play_root}/completion_10
      - paths.data_dir=${out}/data
  play/cities_3:
    command: navlab-data
    overrides:
      - data=streetlearn_play
      - resume=auto
      - data.cities: ${cities_3}
      - data.root=${play_root}/cities_3
      - paths.data_dir=${out}/data
  play/cities_4:
    command: navlab-data
    overrides:
      - data=streetlearn_play
      - resume=auto
      - data.cities: ${cities_4}
      - data.root=${play_root}/cities_4
      - paths.data_dir=${out}/data
  pretrain/steps_lt400:
    command: navlab-pretrain
    params: {seed: "${seeds}"}
    subdir: vep-s\${seed}
    overrides:
      - objective=vep
      - data=streetlearn_play
      - data.cities: ${cities_2}
      - data.root=${play_root}/\${tags.method}
      - paths.data_dir=${out}/data
      - tags.figure=${figure}
      - tags.method=steps_lt400
      - resume=auto
  pretrain/steps_500_800:
    command: navlab-pretrain
    params: {seed: "${seeds}"}
    subdir: vep-s\${seed}
    overrides:
      - objective=vep
      - data=streetlearn_play
      - data.cities: ${cities_2}
      - data.root=${play_root}/\${tags.method}
      - paths.data_dir=${out}/data
      - tags.figure=${figure}
      - tags.method=steps_500_800
      - resume=auto
  pretrain/steps_1000_1400:
    command: navlab-pretrain
    params: {seed: "${seeds}"}
    subdir: vep-s\${seed}
    overrides:
      - objective=vep
      - data=streetlearn_play
      - data.cities: ${cities_2}
      - data.root=${play_root}/\${tags.method}
      - paths.data_dir=${out}/data
      - tags.figure=${figure}
      - tags.method=steps_1000_1400
      - resume=auto
  pretrain/completion_10:
    command: navlab-pretrain
    params: {seed: "${seeds}"}
    subdir: vep-s\${seed}
    overrides:
      - objective=vep
      - data=streetlearn_play
      - data.cities: ${cities_2}
      - data.root=${play_root}/\${tags.method}
      - paths.data_dir=${out}/data
      - tags.figure=${figure}
      - tags.method=completion_10
      - resume=auto
  pretrain/cities_3:
    command: navlab-pretrain
    params: {seed: "${seeds}"}
    subdir: vep-s\${seed}
    overrides:
      - objective=vep
      - data=streetlearn_play
      - data.cities: ${cities_3}
      - data.root=${play_root}/\${tags.method}
      - paths.data_dir=${out}/data
      - tags.figure=${figure}
      - tags.method=cities_3
      - resume=auto
  pretrain/cities_4:
    command: navlab-pretrain
    params: {seed: "${seeds}"}
    subdir: vep-s\${seed}
    overrides:
      - objective=vep
      - data=streetlearn_play
      - data.cities: ${cities_4}
      - data.root=${play_root}/\${tags.method}
      - paths.data_dir=${out}/data
      - tags.figure=${figure}
      - tags.method=cities_4
      - resume=auto
  rl:
    command: navlab-rl
    params: {tags.method: "${methods}", env/city: "${cities}", seed: "${seeds}"}
    subdir: \${tags.method}-\${tags.task}-s\${seed}
    overrides:
      - env=streetlearn
      - paths.data_dir=${out}/data
      - encoder.artifact=${out}/pretrain/\${tags.method}/vep-s\${seed}/encoder.pt
      - tags.figure=${figure}
      - tags.task=\${env.city.name}
      - resume=auto
  figure:
    command: navlab-figure
    overrides:
      - figure=curves
      - runs=${out}/rl
      - figure.panel_by=[tags.task]
      - figure.methods: ${methods}
      - figure.seeds: ${seeds}
      - figure.panels: ${cities}
      - figure.title="Fig. 3.8 quality of play data (VEP, frozen)"
scales:
  # 10,000 play frames per city; 300 pretraining steps; PPO 20,480 frames. Measured (2 cores,
  # 2026-12-15): 21 min 55 s in all; 12 pretrainings 430 s, 24 PPO runs 723 s (docs/figures.md).
  cpu:
    play/steps_lt400: [data.frames_per_city=10000]
    play/steps_500_800: [data.frames_per_city=10000]
    play/steps_1000_1400: [data.frames_per_city=10000]
    play/completion_10: [data.frames_per_city=10000]
    play/cities_3: [data.frames_per_city=10000]
    play/cities_4: [data.frames_per_city=10000]
    pretrain/steps_lt400: [trainer.max_steps=300]
    pretrain/steps_500_800: [trainer.max_steps=300]
    pretrain/steps_1000_1400: [trainer.max_steps=300]
    pretrain/completion_10: [trainer.max_steps=300]
    pretrain/cities_3: [trainer.max_steps=300]
    pretrain/cities_4: [trainer.max_steps=300]
    rl: [ppo.total_frames=20480, ppo.eval_every=0]
  # The thesis's four cities of the figure; the 3rd and 4th training cities, Hudson River and
  # Allegheny, are navlab's choice (fig3_4's order), as are fig3_4's thesis sizes (100,000 play
  # frames per city, 25M PPO frames) and one epoch of pretraining.
  thesis:
    values:
      cities: [wall_street, union_square, allegheny, south_shore]
      cities_2: [wall_street, union_square]
      cities_3: [wall_street, union_square, hudson_river]
      cities_4: [wall_street, union_square, hudson_river, allegheny]
    skip: [cities]
    play/steps_lt400: [data.frames_per_city=100000]
    play/steps_500_800: [data.frames_per_city=100000]
    play/steps_1000_1400: [data.frames_per_city=100000]
    play/completion_10: [data.frames_per_city=100000]
    play/cities_3: [data.frames_per_city=100000]
    play/cities_4: [data.frames_per_city=100000]
    rl: [ppo.total_frames=25000000]
