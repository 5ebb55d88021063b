# Thesis Fig. 2.8: point-goal navigation on pretrained representations. Curves: PPO with the
# thesis's 1-layer policy on each frozen encoder (L_CR = bev_cr, ours; VAE; TCN; Random; and on
# scale=thesis CLIP-RN50) in navlab/PointNav-v0, reward (the share of the route's waypoints
# reached) against frames, mean over seeds with a 95% band. Dotted lines: the success rate of A*
# planning over each encoder's BEV reconstruction (navlab-plan), with the true BEV
# (bev=ground_truth) as the planner's upper bound. TCN, Random and CLIP have no BEV head: a
# decoder-only fit on each frozen encoder (objective=bev_decoder) gives them the one planning uses.
# Planning runs on the held-out towns 100 and 101 (navlab's choice); each job writes metrics.json
# (success_rate, collision_rate, mean_reward, plan_ms): the figure stage draws the PPO curves,
# figure/plan tabulates the planning numbers per encoder (mean ± 95% CI over seeds, n).
#   navlab-sweep fig2_8 [scale=thesis] ['seeds=[0,1,2]'] [-- hydra/launcher=joblib]
figure: fig2_8
out: outputs/sweeps/${figure}
scale: cpu
seeds: [0, 1]
encoders: [bev_cr, vae, tcn, random]   # pretraining objectives (CLIP-RN50 is not one)
methods: ${encoders}                   # the figure's curves
plan_methods: [bev_cr, vae, tcn, random, ground_truth]   # the planning table's rows
own_decoder: [bev_cr, vae]             # their runs hold decoder.pt
decoder_fits: [tcn, random]
plan_towns: [100, 101]
stages:
  data:
    command: navlab-data
    overrides:
      - data=fpv_bev
      - resume=auto
      - paths.data_dir=${out}/data
  pretrain:
    command: navlab-pretrain
    params: {objective: "${encoders}", seed: "${seeds}"}
    subdir: \${tags.method}-s\${seed}
    overrides:
      - data=fpv_bev
      - paths.data_dir=${out}/data
      - tags.figure=${figure}
      - tags.method=\${hydra:runtime.choices.objective}
      - resume=auto
  decoder:
    command: navlab-pretrain
    params: {tags.method: "${decoder_fits}", seed: "${seeds}"}
    subdir: \${tags.method}-s\${seed}
    overrides:
      - objective=bev_decoder
      - data=fpv_bev
      - encoder=artifact
      - encoder.artifact=${out}/pretrain/\${tags.method}-s\${seed}/encoder.pt
      - paths.data_dir=${out}/data
      - tags.figure=${figure}
      - resume=auto
  # CLIP-RN50 (scale=thesis): OpenAI's RN50 from NAVLAB_CLIP_RN50, frozen, with a decoder fit.
  clip:
    command: navlab-pretrain
    params: {seed: "${seeds}"}
    subdir: clip_rn50-s\${seed}
    overrides:
      - objective=bev_decoder
      - data=fpv_bev
      - encoder=clip_rn50
      - paths.data_dir=${out}/data
      - tags.figure=${figure}
      - tags.method=clip_rn50
      - resume=auto
  rl:
    command: navlab-rl
    params: {tags.method: "${encoders}", seed: "${seeds}"}
    subdir: \${tags.method}-s\${seed}
    overrides:
      - env=pointnav
      - encoder.artifact=${out}/pretrain/\${tags.method}-s\${seed}/encoder.pt
      - tags.figure=${figure}
      - tags.task=pointnav
      - resume=auto
  # Under rl/, so that the figure finds its runs beside the others.
  rl/clip_rn50:
    command: navlab-rl
    params: {seed: "${seeds}"}
    subdir: clip_rn50-s\${seed}
    overrides:
      - env=pointnav
      - encoder.artifact=${out}/clip/clip_rn50-s\${seed}/encoder.pt
      - tags.figure=${figure}
      - tags.method=clip_rn50
      - tags.task=pointnav
      - resume=auto
  plan:
    command: navlab-plan
    params: {+tags.method: "${own_decoder}", seed: "${seeds}"}
    subdir: \${tags.method}-s\${seed}
    overrides:
      - encoder.artifact=${out}/pretrain/\${tags.method}-s\${seed}/encoder.pt
      - env.kwargs.town_seeds: ${plan_towns}
      - +tags.figure=${figure}
      - +tags.task=pointnav
  plan/decoder_fits:
    command: navlab-plan
    params: {+tags.method: "${decoder_fits}", seed: "${seeds}"}
    subdir: \${tags.method}-s\${seed}
    overrides:
      - encoder.artifact=${out}/decoder/\${tags.method}-s\${seed}/encoder.pt
      - env.kwargs.town_seeds: ${plan_towns}
      - +tags.figure=${figure}
      - +tags.task=pointnav
  plan/clip_rn50:
    command: navlab-plan
    params: {seed: "${seeds}"}
    subdir: clip_rn50-s\${seed}
    overrides:
      - encoder.artifact=${out}/clip/clip_rn50-s\${seed}/encoder.pt
      - env.kwargs.town_seeds: ${plan_towns}
      - +tags.figure=${figure}
      - +tags.method=clip_rn50
      - +tags.task=pointnav
  plan/ground_truth:
    command: navlab-plan
    params: {seed: "${seeds}"}
    subdir: ground_truth-s\${seed}
    overrides:
      - bev=ground_truth
      - env.kwargs.town_seeds: ${plan_towns}
      - +tags.figure=${figure}
      - +tags.method=ground_truth
      - +tags.task=pointnav
  figure:
    command: navlab-figure
    overrides:
      - figure=curves
      - runs=${out}/rl
      - figure.methods: ${methods}
      - figure.seeds: ${seeds}
      - figure.title="Fig. 2.8 point-goal navigation, frozen encoders"
  figure/plan:
    command: navlab-figure
    overrides:
      - figure=tables
      - runs=${out}/plan
      - figure.file=metrics.json
      - figure.values: [success_rate, collision_rate, mean_reward, plan_ms]
      - figure.methods: ${plan_methods}
      - figure.seeds: ${seeds}
      - figure.title="Fig. 2.8 A* planning on each encoder's BEV"
scales:
  # Nature-CNN on 3,000-frame splits, 300 steps; PPO (ppo=cpu) 20,480 frames in 8 envs of the
  # training towns, discrete (throttle, steer) pairs. Measured (2 cores, 2026-12-15): 20 min 43 s
  # in all; 8 pretrainings 171 s, 8 PPO runs 559 s, 175 s a planning stage (docs/figures.md).
  cpu:
    skip: [clip, rl/clip_rn50, plan/clip_rn50]
    data: [data.frames_per_split=3000]
    pretrain: [trainer.max_steps=300, trainer.max_epochs=-1, optimizer.lr=1e-3]
    decoder: [trainer.max_steps=300, trainer.max_epochs=-1, optimizer.lr=1e-3]
    rl: [ppo.total_frames=20480, ppo.eval_every=0]
  # The thesis: ResNet-50 (ImageNet init from NAVLAB_RESNET50, as fig2_5) and CLIP-RN50, the
  # continuous (throttle, steer) actions, 140,000 frames per split. Not in the thesis text, so
  # chosen: one epoch of pretraining on a GPU, 5M PPO frames with the frozen encoder on the GPU,
  # 100 planning episodes per job.
  thesis:
    values:
      methods: [bev_cr, vae, tcn, random, clip_rn50]
      plan_methods: [bev_cr, vae, tcn, random, clip_rn50, ground_truth]
    data: [data.frames_per_split=140000]
    pretrain: [encoder=resnet50, "encoder.weights_path=\\${oc.env:NAVLAB_RESNET50,null}",
               trainer=gpu, trainer.max_epochs=1]
    decoder: [trainer=gpu, trainer.max_epochs=1]
    clip: [trainer=gpu, trainer.max_epochs=1]
    rl: [env.kwargs.actions=continuous, ppo.total_frames=5000000, encoder.device=cuda]
    rl/clip_rn50: [env.kwargs.actions=continuous, ppo.total_frames=5000000, encoder.device=cuda]
    plan: [episodes=100]
    plan/decoder_fits: [episodes=100]
    plan/clip_rn50: [episodes=100]
    plan/ground_truth: [episodes=100]
