# Thesis Fig. 3.7, two figures of frozen-encoder PPO in StreetLearn cities (mean over seeds, 95%
# band, a panel per city):
# (a) early stopping: VEP pretrained on play data of 2 or of 4 cities, each stopped after a share
#     of an epoch (trainer.max_epochs: 1, 0.5, 0.25); with 4 cities fewer iterations suffice.
#     Half an epoch of 4 cities is as many iterations as a whole epoch of 2.
# (b) batch size: VEP against TCN and TCN+ (objective=tcn_plus: TCN triplets drawn in VEP's
#     batch structure, b_t tasks per group), all on the 2 cities for a whole epoch. navlab's
#     data.datamodule.batch_size counts the triplets of every objective, so VEP's bG x bT and
#     TCN's batch are equal already: the thesis's doubling of TCN's batch is built in, and TCN+
#     equals VEP's batch and iterations. (b)'s VEP run repeats (a)'s 2-city whole epoch.
# scale=cpu: offline synthetic cities (made by the first stage), 4 training cities, PPO in an
# unseen one; scale=thesis: the official download (paths.streetlearn_dir or
# NAVLAB_STREETLEARN_DIR), the first two or four of fig3_4's order as training cities.
#   navlab-sweep fig3_7 [scale=thesis] ['seeds=[0,1,2]'] [-- hydra/launcher=joblib]
#   navlab-sweep fig3_7 --stages cities,play,pretrain/vep_2c,pretrain/vep_4c,rl_early_stop,figure_early_stop
figure: fig3_7
out: outputs/sweeps/${figure}
scale: cpu
seeds: [0, 1]
stops: [1.0, 0.25]                 # trainer.max_epochs of (a)
early_stop_methods: [vep_2c_e1.0, vep_2c_e0.25, vep_4c_e1.0, vep_4c_e0.25]
batch_methods: [vep, tcn, tcn_plus]
cities: [synthetic_4]              # PPO's
train_cities_2: [synthetic_0, synthetic_1]
train_cities_4: [synthetic_0, synthetic_1, synthetic_2, synthetic_3]
stages:
  cities:
    command: navlab-data
    params: {data.seed: [0, 1, 2, 3, 4]}
    subdir: city\${data.seed}
    overrides:
      - data=synthetic_city
      - resume=auto
      - paths.data_dir=${out}/data
  play:   # every training city's play data; the 2-city runs read the first two
    command: navlab-data
    overrides:
      - data=streetlearn_play
      - resume=auto
      - data.cities: ${train_cities_4}
      - paths.data_dir=${out}/data
  pretrain/vep_2c:
    command: navlab-pretrain
    params: {trainer.max_epochs: "${stops}", seed: "${seeds}"}
    subdir: e\${trainer.max_epochs}-s\${seed}
    overrides:
      - objective=vep
      - data=streetlearn_play
      - data.cities: ${train_cities_2}
      - paths.data_dir=${out}/data
      - tags.figure=${figure}
      - tags.method=vep_2c_e\${trainer.max_epochs}
      - resume=auto
  pretrain/vep_4c:
    command: navlab-pretrain
    params: {trainer.max_epochs: "${stops}", seed: "${seeds}"}
    subdir: e\${trainer.max_epochs}-s\${seed}
    overrides:
      - objective=vep
      - data=streetlearn_play
      - data.cities: ${train_cities_4}
      - paths.data_dir=${out}/data
      - tags.figure=${figure}
      - tags.method=vep_4c_e\${trainer.max_epochs}
      - resume=auto
  pretrain/batch:
    command: navlab-pretrain
    params: {objective: "${batch_methods}", seed: "${seeds}"}
    subdir: \${tags.method}-s\${seed}
    overrides:
      - data=streetlearn_play
      - data.cities: ${train_cities_2}
      - trainer.max_epochs=1
      - paths.data_dir=${out}/data
      - tags.figure=${figure}
      - tags.method=\${hydra:runtime.choices.objective}
      - resume=auto
  rl_early_stop:
    command: navlab-rl
    params: {+tags.cities: [2c, 4c], +tags.stop: "${stops}", env/city: "${cities}",
             seed: "${seeds}"}
    subdir: \${tags.method}-\${tags.task}-s\${seed}
    overrides:
      - env=streetlearn
      - paths.data_dir=${out}/data
      - encoder.artifact=${out}/pretrain/vep_\${tags.cities}/e\${tags.stop}-s\${seed}/encoder.pt
      - tags.figure=${figure}
      - tags.method=vep_\${tags.cities}_e\${tags.stop}
      - tags.task=\${env.city.name}
      - resume=auto
  rl_batch:
    command: navlab-rl
    params: {tags.method: "${batch_methods}", env/city: "${cities}", seed: "${seeds}"}
    subdir: \${tags.method}-\${tags.task}-s\${seed}
    overrides:
      - env=streetlearn
      - paths.data_dir=${out}/data
      - encoder.artifact=${out}/pretrain/batch/\${tags.method}-s\${seed}/encoder.pt
      - tags.figure=${figure}
      - tags.task=\${env.city.name}
      - resume=auto
  figure_early_stop:
    command: navlab-figure
    overrides:
      - figure=curves
      - runs=${out}/rl_early_stop
      - figure.name=early_stop
      - figure.panel_by=[tags.task]
      - figure.methods: ${early_stop_methods}
      - figure.seeds: ${seeds}
      - figure.panels: ${cities}
      - figure.title="Fig. 3.7a early stopping, 2 vs 4 training cities"
  figure_batch:
    command: navlab-figure
    overrides:
      - figure=curves
      - runs=${out}/rl_batch
      - figure.name=batch
      - figure.panel_by=[tags.task]
      - figure.methods: ${batch_methods}
      - figure.seeds: ${seeds}
      - figure.panels: ${cities}
      - figure.title="Fig. 3.7b VEP vs TCN and TCN+ at equal batch and iterations"
scales:
  # 5,000 play frames per city: an epoch is ~280 steps of 32 on 2 cities, ~560 on 4; PPO 20,480
  # frames. Measured (2 cores, 2026-12-15): 26 min 13 s in all (docs/figures.md).
  cpu:
    play: [data.frames_per_city=5000]
    rl_early_stop: [ppo.total_frames=20480, ppo.eval_every=0]
    rl_batch: [ppo.total_frames=20480, ppo.eval_every=0]
  # The thesis's cities and PPO length (fig3_4's thesis scale: 100,000 play frames per city, 25M
  # frames); chosen, as the text gives neither: early stops at 1, 1/2 and 1/4 epoch (upstream
  # stopped VEP early at a share of an epoch), Hudson River and Allegheny as the 3rd and 4th
  # training cities, PPO in all six cities.
  thesis:
    values:
      stops: [1.0, 0.5, 0.25]
      early_stop_methods: [vep_2c_e1.0, vep_2c_e0.5, vep_2c_e0.25, vep_4c_e1.0, vep_4c_e0.5,
                           vep_4c_e0.25]
      cities: [wall_street, union_square, hudson_river, allegheny, south_shore, cmu]
      train_cities_2: [wall_street, union_square]
      train_cities_4: [wall_street, union_square, hudson_river, allegheny]
    skip: [cities]
    play: [data.frames_per_city=100000]
    rl_early_stop: [ppo.total_frames=25000000]
    rl_batch: [ppo.total_frames=25000000]
