# Thesis Fig. 2.6: the ASC / TSC ablation over temporal sequences. Per test sequence (an episode of
# an unseen town) and mode (perception alone, ASC, TSC, ASC + TSC), the accuracy per road class of
# the decoded BEV's nearest class prototype, and its MSE and CE against the recorded BEV: the
# perception model L_CR (bev_cr, ours) against the CNN classifier baseline (bev_classifier), each
# with its memory model (MDN-LSTM, objective=mdn_rnn on the frozen encoder's embedded sequences).
# The classifier has no BEV head, so a decoder-only fit on its frozen encoder gives it the decoder
# the table needs. The thesis's lower table is a real robot sequence; here sequences.corrupt
# replaces that share of frames by noise (a glitching camera), where TSC should reject them.
# Each navlab-eval job writes sequences_heldout.json/.md: one table per (encoder, corruption, seed).
# The figure stage (figure=tables) averages them over seeds: per mode a table of ACC, MSE, CE
# (the mean over the test sequences), a row per encoder, a column per corruption.
#   navlab-sweep fig2_6 [scale=thesis] ['seeds=[0,1,2]'] [-- hydra/launcher=joblib]
figure: fig2_6
out: outputs/sweeps/${figure}
scale: cpu
seeds: [0, 1]
methods: [bev_cr, bev_classifier]
decoder_fits: [bev_classifier]   # their runs have no decoder.pt
corrupt: [0.0, 0.2]              # share of noise frames; 0.2 is navlab's choice
stages:
  data:
    command: navlab-data
    overrides:
      - data=fpv_bev
      - resume=auto
      - paths.data_dir=${out}/data
  pretrain:
    command: navlab-pretrain
    params: {objective: "${methods}", seed: "${seeds}"}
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
  memory:
    command: navlab-pretrain
    params: {tags.method: "${methods}", seed: "${seeds}"}
    subdir: \${tags.method}-s\${seed}
    overrides:
      - objective=mdn_rnn
      - data=embedded_sequences
      - data.encoder_artifact=${out}/pretrain/\${tags.method}-s\${seed}/encoder.pt
      - paths.data_dir=${out}/data
      - tags.figure=${figure}
      - resume=auto
  eval:
    command: navlab-eval
    params: {+tags.method: [bev_cr], sequences.corrupt: "${corrupt}", seed: "${seeds}"}
    subdir: \${tags.method}-c\${sequences.corrupt}-s\${seed}
    overrides:
      - table=sequences
      - split=heldout
      - run=${out}/pretrain/\${tags.method}-s\${seed}
      - sequences.memory=${out}/memory/\${tags.method}-s\${seed}/memory.pt
      - paths.data_dir=${out}/data
      - +tags.figure=${figure}
      - +tags.task=heldout-c\${sequences.corrupt}
  # Under eval/ too, so that every table of the figure lies below one directory.
  eval/decoder_fits:
    command: navlab-eval
    params: {+tags.method: "${decoder_fits}", sequences.corrupt: "${corrupt}", seed: "${seeds}"}
    subdir: \${tags.method}-c\${sequences.corrupt}-s\${seed}
    overrides:
      - table=sequences
      - split=heldout
      - run=${out}/decoder/\${tags.method}-s\${seed}
      - sequences.memory=${out}/memory/\${tags.method}-s\${seed}/memory.pt
      - paths.data_dir=${out}/data
      - +tags.figure=${figure}
      - +tags.task=heldout-c\${sequences.corrupt}
  figure:
    command: navlab-figure
    overrides:
      - figure=tables
      - runs=${out}/eval
      - figure.file=sequences_heldout.json
      - figure.values:
          - "rows.mode:perception.mean.acc"
          - "rows.mode:asc.mean.acc"
          - "rows.mode:tsc.mean.acc"
          - "rows.mode:asc_tsc.mean.acc"
          - "rows.mode:perception.mean.mse"
          - "rows.mode:asc.mean.mse"
          - "rows.mode:tsc.mean.mse"
          - "rows.mode:asc_tsc.mean.mse"
          - "rows.mode:perception.mean.ce"
          - "rows.mode:asc.mean.ce"
          - "rows.mode:tsc.mean.ce"
          - "rows.mode:asc_tsc.mean.ce"
      - figure.panel_by: [tags.task]
      - figure.methods: ${methods}
      - figure.seeds: ${seeds}
      - figure.title="Fig. 2.6 ASC / TSC ablation over test sequences"
scales:
  # Nature-CNN on 3,000-frame splits, 300 steps; the memory model 300 steps of 16 windows of 32.
  # Measured (2 cores, 2026-12-15): 10 min 35 s in all; 4 pretrainings 166 s, 2 decoder fits
  # 165 s, 4 memories 137 s, 16 evals 143 s (docs/figures.md).
  cpu:
    data: [data.frames_per_split=3000]
    pretrain: [trainer.max_steps=300, trainer.max_epochs=-1, optimizer.lr=1e-3]
    decoder: [trainer.max_steps=300, trainer.max_epochs=-1, optimizer.lr=1e-3]
    memory: [trainer.max_steps=300, trainer.max_epochs=-1, optimizer.lr=1e-3]
  # The thesis: ImageNet-initialised ResNet-50 (NAVLAB_RESNET50, as fig2_5), 140,000 frames per
  # split, five test sequences (sequences.episodes, the default), TSC's cosine rho 0.8; the
  # memory model's upstream sizes (latent from the encoder, LSTM 256, 5 Gaussians). Chosen: one
  # epoch for each model, on a GPU.
  thesis:
    data: [data.frames_per_split=140000]
    pretrain: [encoder=resnet50, "encoder.weights_path=\\${oc.env:NAVLAB_RESNET50,null}",
               trainer=gpu, trainer.max_epochs=1]
    decoder: [trainer=gpu, trainer.max_epochs=1]
    memory: [trainer=gpu, trainer.max_epochs=1]
