# Thesis Fig. 3.6: PPO on the frozen VEP encoder against the end-to-end baseline (encoder=e2e: the
# same Nature-CNN, randomly initialised and trained with the policy on each task) in StreetLearn
# cities, reward against wall-clock seconds (figure.x=wall_s, not counting VEP's pretraining, as
# the thesis), mean over seeds with a 95% band, one panel per city. VEP is pretrained on play data
# of the first two cities (the thesis: Wall Street and Union Square); both methods train for the
# same number of frames, so the frozen encoder's curve ends sooner.
# scale=cpu: offline synthetic cities (made by the first stage), PPO in the two unseen ones;
# scale=thesis: the thesis's six cities, cut from the official download (paths.streetlearn_dir or
# NAVLAB_STREETLEARN_DIR).
#   navlab-sweep fig3_6 [scale=thesis] ['seeds=[0,1,2]'] [-- hydra/launcher=joblib]
figure: fig3_6
out: outputs/sweeps/${figure}
scale: cpu
seeds: [0, 1]
methods: [vep, e2e]
cities: [synthetic_2, synthetic_3]
train_cities: [synthetic_0, synthetic_1]
stages:
  cities:
    command: navlab-data
    params: {data.seed: [0, 1, 2, 3]}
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
    params: {seed: "${seeds}"}
    subdir: vep-s\${seed}
    overrides:
      - objective=vep
      - data=streetlearn_play
      - data.cities: ${train_cities}
      - paths.data_dir=${out}/data
      - tags.figure=${figure}
      - tags.method=vep
      - resume=auto
  rl:
    command: navlab-rl
    params: {env/city: "${cities}", seed: "${seeds}"}
    subdir: vep-\${tags.task}-s\${seed}
    overrides:
      - env=streetlearn
      - paths.data_dir=${out}/data
      - encoder.artifact=${out}/pretrain/vep-s\${seed}/encoder.pt
      - tags.figure=${figure}
      - tags.method=vep
      - tags.task=\${env.city.name}
      - resume=auto
  # Under rl/, so that the figure finds both methods' runs below one directory.
  rl/e2e:
    command: navlab-rl
    params: {env/city: "${cities}", seed: "${seeds}"}
    subdir: e2e-\${tags.task}-s\${seed}
    overrides:
      - env=streetlearn
      - encoder=e2e
      - paths.data_dir=${out}/data
      - tags.figure=${figure}
      - tags.method=e2e
      - tags.task=\${env.city.name}
      - resume=auto
  figure:
    command: navlab-figure
    overrides:
      - figure=curves
      - runs=${out}/rl
      - figure.x=wall_s
      - figure.x_label="wall-clock s"
      - figure.panel_by=[tags.task]
      - figure.methods: ${methods}
      - figure.seeds: ${seeds}
      - figure.panels: ${cities}
      - figure.title="Fig. 3.6 navigation, frozen VEP vs end-to-end"
scales:
  # PPO runs ~620 steps/s on the frozen encoder and ~50 end to end, so the e2e runs are most of
  # the sweep (measured, 2 cores, 2026-12-15: 22 of its 27 min 15 s; docs/figures.md). 16,384
  # frames: the 8 envs end their 700-step episodes three times (8,192 ended them once: one point
  # a run, no curve).
  cpu:
    pretrain: [trainer.max_steps=300]
    rl: [ppo.total_frames=16384, ppo.eval_every=0]
    rl/e2e: [ppo.total_frames=16384, ppo.eval_every=0]
  # The thesis: 20M frames for both methods, in its six cities; play data as fig3_4's thesis
  # scale (100,000 frames per city: navlab's choice, the thesis gives none).
  thesis:
    values:
      cities: [wall_street, union_square, hudson_river, allegheny, south_shore, cmu]
      train_cities: [wall_street, union_square]
    skip: [cities]
    play: [data.frames_per_city=100000]
    pretrain: []
    rl: [ppo.total_frames=20000000]
    rl/e2e: [ppo.total_frames=20000000]
