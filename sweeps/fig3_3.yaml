# Thesis Fig. 3.3: frozen-encoder PPO on the six Atari shooters, one curve per pretraining method
# (VEP, TCN, SOM, VIP, Random), mean over seeds with a 95% band.
# Pretraining on play data of the two training games; PPO on each of the six games.
#   navlab-sweep fig3_3 [scale=thesis] ['seeds=[0,1,2]'] [-- hydra/launcher=joblib]
figure: fig3_3
out: outputs/sweeps/${figure}
scale: cpu
seeds: [0, 1]
methods: [vep, tcn, som, vip, random]
games: [DemonAttack, SpaceInvaders, Phoenix, AirRaid, Carnival, BeamRider]
stages:
  data:
    command: navlab-data
    overrides:
      - data=atari_play
      - resume=auto
      - data.games=[DemonAttack,SpaceInvaders]
      - paths.data_dir=${out}/data
  pretrain:
    command: navlab-pretrain
    params: {objective: "${methods}", seed: "${seeds}"}
    subdir: \${tags.method}-s\${seed}
    overrides:
      - paths.data_dir=${out}/data
      - data.games=[DemonAttack,SpaceInvaders]
      - tags.figure=${figure}
      - tags.method=\${hydra:runtime.choices.objective}
      - resume=auto
  rl:
    command: navlab-rl
    params: {tags.method: "${methods}", env.game: "${games}", seed: "${seeds}"}
    subdir: \${tags.method}-\${tags.task}-s\${seed}
    overrides:
      - env=atari
      - encoder.artifact=${out}/pretrain/\${tags.method}-s\${seed}/encoder.pt
      - tags.figure=${figure}
      - tags.task=\${env.game}
      - resume=auto
  figure:
    command: navlab-figure
    overrides:
      - figure=curves
      - runs=${out}/rl
      - figure.panel_by=[tags.task]
      - figure.methods: ${methods}
      - figure.seeds: ${seeds}
      - figure.panels: ${games}
      - figure.title="Fig. 3.3 Atari, frozen encoders"
scales:
  # Measured (2 cores, 2026-12-15): ~72 s a pretraining, 213 s a PPO run alone or 97 s a run
  # with -- hydra/launcher=joblib (2 at a time): about 1 h 50 min in all (docs/figures.md).
  cpu:
    data: [data.frames_per_game=30000, data.shard_size=5000]
    pretrain: [experiment=atari_quickstart]
    rl: [ppo=cpu, ppo.total_frames=102400]
  thesis:   # play data of 100k frames per game, upstream RLlib PPO sizes (25M frames)
    data: [data.frames_per_game=100000]
    pretrain: []
    rl: [ppo=thesis_atari]
