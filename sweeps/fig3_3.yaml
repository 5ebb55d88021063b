# Thesis Fig. 3.3: frozen-encoder PPO on the six Atari shooters, one curve per pretraining method
# (VEP, TCN, SOM, VIP, Random), mean over seeds with a 95% band.
# Pretraining on play data of the two training games; PPO on each of the six games. Play data of
# the four held-out games is recorded too, never pretrained on: each pretraining's value probe
# scores every game (the transfer probe, table probe/), and the claims table gives each thesis
# claim a verdict from paired differences over seeds (claims/claims.md).
#   navlab-sweep fig3_3 [scale=thesis] ['seeds=[0,1,2]'] [-- hydra/launcher=joblib]
figure: fig3_3
out: outputs/sweeps/${figure}
scale: cpu
seeds: [0, 1, 2, 3, 4]
methods: [vep, tcn, som, vip, random]
rl_methods: [vep, tcn, som, vip, random, random_policy, vep_indomain]   # + floor, ceiling
train_games: [DemonAttack, SpaceInvaders]
heldout_games: [Phoenix, AirRaid, Carnival, BeamRider]
games: [DemonAttack, SpaceInvaders, Phoenix, AirRaid, Carnival, BeamRider]
agent_games: ["[DemonAttack]", "[SpaceInvaders]"]   # one navlab-data job per training game
stages:
  data:
    command: navlab-data
    overrides:
      - data=atari_play
      - resume=auto
      - {data.games: "${games}"}
      - paths.data_dir=${out}/data
  pretrain:
    command: navlab-pretrain
    params: {objective: "${methods}", seed: "${seeds}"}
    subdir: \${tags.method}-s\${seed}
    overrides:
      - paths.data_dir=${out}/data
      - {data.games: "${train_games}"}
      - {probe.games: "${games}"}
      - tags.figure=${figure}
      - tags.method=\${hydra:runtime.choices.objective}
      - resume=auto
  probe:
    command: navlab-figure
    overrides:
      - figure=tables
      - runs=${out}/pretrain
      - out=${out}/probe
      - figure.file=manifest.json
      - figure.values=[outputs.probe.Phoenix.r2,outputs.probe.AirRaid.r2,outputs.probe.Carnival.r2,outputs.probe.BeamRider.r2,outputs.probe.DemonAttack.r2,outputs.probe.SpaceInvaders.r2]
      - figure.methods: ${methods}
      - figure.seeds: ${seeds}
      - figure.title="Fig. 3.3 value probe R^2 on held-out episodes (Phoenix, AirRaid, Carnival, BeamRider never pretrained on)"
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
  floor:   # the uniform random policy, through the same env and PPO loop, never updated
    command: navlab-rl
    params: {env.game: "${games}", seed: "${seeds}"}
    dir: rl
    subdir: random_policy-\${tags.task}-s\${seed}
    overrides:
      - env=atari
      - encoder.artifact=${out}/pretrain/random-s\${seed}/encoder.pt
      - ppo.learn=false
      - ppo.eval_every=0
      - tags.method=random_policy
      - tags.figure=${figure}
      - tags.task=\${env.game}
      - resume=auto
  indomain:   # the ceiling's encoders: VEP pretrained on each held-out game's own play data
    command: navlab-pretrain
    params: {tags.task: "${heldout_games}", seed: "${seeds}"}
    subdir: vep_indomain-\${tags.task}-s\${seed}
    overrides:
      - objective=vep
      - paths.data_dir=${out}/data
      - data.games=[\${tags.task}]
      - tags.figure=${figure}
      - tags.method=vep_indomain
      - resume=auto
  probe_indomain:   # the probe's ceiling: each held-out game's own in-domain encoder, scored on
    # that game's validation episodes (a smaller test split than the transfer probe's half)
    command: navlab-figure
    overrides:
      - figure=tables
      - runs=${out}/indomain
      - out=${out}/probe_indomain
      - figure.file=manifest.json
      - {figure.values: ["outputs.probe.{panel}.r2"]}
      - figure.panel_by=[tags.task]
      - figure.seeds: ${seeds}
      - figure.panels: ${heldout_games}
      - figure.title="Fig. 3.3 value probe R^2 of VEP pretrained on the game itself (ceiling)"
  ceiling:   # PPO on the in-domain encoders (end to end is ~30 min a run on 2 CPU cores)
    command: navlab-rl
    params: {env.game: "${heldout_games}", seed: "${seeds}"}
    dir: rl
    subdir: vep_indomain-\${tags.task}-s\${seed}
    overrides:
      - env=atari
      - encoder.artifact=${out}/indomain/vep_indomain-\${env.game}-s\${seed}/encoder.pt
      - tags.method=vep_indomain
      - tags.figure=${figure}
      - tags.task=\${env.game}
      - resume=auto
  agent_data:   # play data of a trained agent, as upstream's: each training game's PPO run on
    # the frozen random encoder (seed 0, from the rl stage) plays it, sampling its policy
    command: navlab-data
    params: {data.games: "${agent_games}"}
    subdir: \${data.games.0}
    overrides:
      - data=atari_play
      - resume=auto
      - data.agent=policy
      - data.policy=${out}/rl/random-\${data.games.0}-s0
      - paths.data_dir=${out}/data_agent
  pretrain_agent:   # the same pretrainings on the agent's play data (the Atari side of Fig. 3.8)
    command: navlab-pretrain
    params: {objective: "${methods}", seed: "${seeds}"}
    subdir: \${tags.method}-s\${seed}
    overrides:
      - paths.data_dir=${out}/data_agent
      - {data.games: "${train_games}"}
      - {probe.games: "${games}"}
      - probe.root=${out}/data/atari_play
      - tags.figure=${figure}
      - tags.method=\${hydra:runtime.choices.objective}_agent
      - resume=auto
  probe_agent:
    command: navlab-figure
    overrides:
      - figure=tables
      - runs=${out}/pretrain_agent
      - out=${out}/probe_agent
      - figure.file=manifest.json
      - figure.values=[outputs.probe.Phoenix.r2,outputs.probe.AirRaid.r2,outputs.probe.Carnival.r2,outputs.probe.BeamRider.r2,outputs.probe.DemonAttack.r2,outputs.probe.SpaceInvaders.r2]
      - figure.seeds: ${seeds}
      - figure.title="Fig. 3.3 value probe R^2, encoders pretrained on a trained agent's play data"
  play_scores:   # how well each play-data condition's player played
    command: navlab-figure
    overrides:
      - figure=play_scores
      - runs=${out}
      - out=${out}/play_scores
      - figure.sources=[data/atari_play,data_agent/atari_play]
  figure:
    command: navlab-figure
    overrides:
      - figure=curves
      - runs=${out}/rl
      - figure.panel_by=[tags.task]
      - figure.methods: ${rl_methods}
      - figure.seeds: ${seeds}
      - figure.panels: ${games}
      - figure.title="Fig. 3.3 Atari, frozen encoders"
  claims:
    command: navlab-figure
    overrides:
      - figure=claims
      - runs=${out}
      - out=${out}/claims
      - figure.title="Fig. 3.3 claims"
      - figure.claims:
          - claim: "check, not a thesis claim: this scale separates the floor (uniform random policy) from the ceiling (VEP pretrained in domain) by > 3x their 95% half-widths on >= 3 of the 4 unseen games"
            source: rl
            metric: auc
            panel_by: [tags.task]
            method: vep_indomain
            baselines: [random_policy]
            panels: ${heldout_games}
            kind: apart
            factor: 3
            min_panels: 3
          - claim: "VEP learns representations that relate to general objectives and generalize to the out-of-distribution (value probe R^2 on unseen games)"
            source: pretrain
            metric: outputs.probe.{panel}.r2
            file: manifest.json
            method: vep
            baselines: [tcn, som, vip, random]
            panels: ${heldout_games}
          - claim: "play data of a trained agent, as upstream recorded it, gives VEP a better value probe on unseen games than sticky-fire random play (does play-data quality matter?)"
            source: [pretrain, pretrain_agent]
            metric: outputs.probe.{panel}.r2
            file: manifest.json
            method: vep_agent
            baselines: [vep]
            panels: ${heldout_games}
          - claim: "the pretrained encoder is able to outperform baselines on the in-distribution"
            source: rl
            metric: auc
            panel_by: [tags.task]
            method: vep
            baselines: [tcn, som, vip, random]
            panels: ${train_games}
          - claim: "This margin is increased in the transfer experiments (VEP beats the baselines on unseen games)"
            source: rl
            metric: auc
            panel_by: [tags.task]
            method: vep
            baselines: [tcn, som, vip, random]
            panels: ${heldout_games}
          - claim: "most notably on Phoenix, with nearly 2x improvement over baselines (up to 2x on unseen games)"
            source: rl
            metric: final
            panel_by: [tags.task]
            method: vep
            baselines: [tcn, som, vip, random]
            panels: ${heldout_games}
            kind: ratio
            ratio: 2.0
scales:
  # Measured (2 cores, -- hydra/launcher=joblib, 2 jobs at a time, 2026-12-22): data 91 s; the
  # 25 pretrainings with the six-game probe 2,974 s. Not measured yet at 5 seeds: the RL stages
  # (2026-12-15, the 2-seed sweep: 213 s a PPO run alone, 97 s a run with joblib) and the rest.
  cpu:
    data: [data.frames_per_game=30000, data.shard_size=5000]
    pretrain: [experiment=atari_quickstart]
    rl: [ppo=cpu, ppo.total_frames=102400]
    floor: [ppo=cpu, ppo.total_frames=102400]
    agent_data: [data.frames_per_game=30000, data.shard_size=5000]
    pretrain_agent: [experiment=atari_quickstart]
    indomain: [experiment=atari_quickstart]
    ceiling: [ppo=cpu, ppo.total_frames=102400]
  thesis:   # play data of 100k frames per game, upstream RLlib PPO sizes (25M frames)
    data: [data.frames_per_game=100000]
    pretrain: []
    rl: [ppo=thesis_atari]
    floor: [ppo=thesis_atari]
    agent_data: [data.frames_per_game=100000]
    pretrain_agent: []
    indomain: []
    ceiling: [ppo=thesis_atari]
