# Thesis Fig. 3.4: frozen-encoder PPO in six StreetLearn cities, one curve per pretraining method,
# mean over seeds with a 95% band. Play data of the first two cities (the thesis: Wall Street and
# Union Square) trains the encoders; PPO runs in each city on the frozen encoder + odometry.
# scale=cpu: six offline synthetic cities (made by the first stage); scale=thesis: the thesis's
# cities, cut from the official download (paths.streetlearn_dir or NAVLAB_STREETLEARN_DIR).
#   navlab-sweep fig3_4 [scale=thesis] ['seeds=[0,1,2]'] [-- hydra/launcher=joblib]
figure: fig3_4
out: outputs/sweeps/${figure}
scale: cpu
seeds: [0, 1]
methods: [vep, tcn, som, vip, random]
cities: [synthetic_0, synthetic_1, synthetic_2, synthetic_3, synthetic_4, synthetic_5]
train_cities: [synthetic_0, synthetic_1]
stages:
  cities:
    command: navlab-data
    params: {data.seed: [0, 1, 2, 3, 4, 5]}
    subdir: city\${data.seed}
    overrides:
      - data=synthetic_city
      - resume=auto
      - paths.data_dir=${out}/data
  play:
    command: navlab-data
    overrides:
      - data=streetlearn_play
      - resume=auto
      - data.cities: ${train_cities}
      - paths.data_dir=${out}/data
  pretrain:
    command: navlab-pretrain
    params: {objective: "${methods}", seed: "${seeds}"}
    subdir: \${tags.method}-s\${seed}
    overrides:
      - data=streetlearn_play
      - data.cities: ${train_cities}
      - paths.data_dir=${out}/data
      - tags.figure=${figure}
      - tags.method=\${hydra:runtime.choices.objective}
      - resume=auto
  rl:
    command: navlab-rl
    params: {tags.method: "${methods}", env/city: "${cities}", seed: "${seeds}"}
    subdir: \${tags.method}-\${tags.task}-s\${seed}
    overrides:
      - env=streetlearn
      - paths.data_dir=${out}/data
      - encoder.artifact=${out}/pretrain/\${tags.method}-s\${seed}/encoder.pt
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
      - figure.title="Fig. 3.4 navigation, frozen encoders"
scales:
  # Synthetic cities. Measured (2 cores, 2026-12-15) with -- hydra/launcher=joblib: 10
  # pretrainings 396 s, 60 PPO runs a median 96 s each (2 at a time): about 1 h (docs/figures.md).
  cpu:
    pretrain: [trainer.max_steps=300]
    rl: [ppo.total_frames=51200, ppo.eval_every=0]
  thesis:
    values:
      cities: [wall_street, union_square, hudson_river, allegheny, south_shore, cmu]
      train_cities: [wall_street, union_square]
    skip: [cities]
    play: [data.frames_per_city=100000]
    pretrain: []
    rl: [ppo.total_frames=25000000]
