# Thesis Fig. 2.5: per road class (the six BEV layouts), how well each frozen perception encoder
# places an unseen view: accuracy by the nearest ASC anchor, by the reconstruction's nearest class
# prototype or by the classifier head, and the reconstruction's IoU / MSE / CE, on an unseen
# simulator town (the upper table: split=heldout) and on a street-view-like shifted set (the lower
# table: split=shifted, navlab's stand-in for the Google Street View crops). Encoders: L_CR (bev_cr,
# ours), the VAE, the ResNet classifier baseline (bev_classifier), TCN and Random; TCN and Random
# have no BEV head, so a decoder-only fit on each frozen encoder (objective=bev_decoder) gives them
# one. The real-world success rates of the figure have no stand-in here.
# Each navlab-eval job writes classes_<split>.json/.md: one table per (encoder, split, seed).
# The figure stage (figure=tables) averages them over seeds: a table per score, a row per
# encoder, a column per split (mean ± 95% CI, n), with report.md listing the missing runs; the
# heads an encoder lacks (TCN/Random: no classifier) are listed there, not guessed.
#   navlab-sweep fig2_5 [scale=thesis] ['seeds=[0,1,2]'] [-- hydra/launcher=joblib]
figure: fig2_5
out: outputs/sweeps/${figure}
scale: cpu
seeds: [0, 1]
methods: [bev_cr, vae, bev_classifier, tcn, random]
own_heads: [bev_cr, vae, bev_classifier]   # their runs hold decoder.pt or classifier.pt
decoder_fits: [tcn, random]                # given a decoder by the decoder stage
splits: [heldout, shifted]
stages:
  data:
    command: navlab-data
    overrides:
      - data=fpv_bev
      - resume=auto
      - paths.data_dir=${out}/data
  shifted:
    command: navlab-data
    overrides:
      - data=fpv_bev_shifted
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
  eval:
    command: navlab-eval
    params: {+tags.method: "${own_heads}", split: "${splits}", seed: "${seeds}"}
    subdir: \${tags.method}-\${split}-s\${seed}
    overrides:
      - table=classes
      - run=${out}/pretrain/\${tags.method}-s\${seed}
      - paths.data_dir=${out}/data
      - +tags.figure=${figure}
      - +tags.task=\${split}
  # Under eval/ too, so that every table of the figure lies below one directory.
  eval/decoder_fits:
    command: navlab-eval
    params: {+tags.method: "${decoder_fits}", split: "${splits}", seed: "${seeds}"}
    subdir: \${tags.method}-\${split}-s\${seed}
    overrides:
      - table=classes
      - run=${out}/decoder/\${tags.method}-s\${seed}
      - paths.data_dir=${out}/data
      - +tags.figure=${figure}
      - +tags.task=\${split}
  figure:
    command: navlab-figure
    overrides:
      - figure=tables
      - runs=${out}/eval
      - figure.file=classes_*.json
      - figure.values: [anchor_accuracy.mean, prototype_accuracy.mean, classifier_accuracy.mean,
                        reconstruction.iou, reconstruction.mse, reconstruction.ce]
      - figure.panel_by: [tags.task]
      - figure.methods: ${methods}
      - figure.seeds: ${seeds}
      - figure.panels: ${splits}
      - figure.title="Fig. 2.5 road-class accuracy and BEV reconstruction, frozen encoders"
scales:
  # Nature-CNN on 3,000-frame splits, 300 steps. Measured (2 cores, 2026-12-15): 6 min 10 s in
  # all; 10 pretrainings 178 s, 4 decoder fits 106 s, 16 evals 50 s (docs/figures.md).
  cpu:
    data: [data.frames_per_split=3000]
    shifted: [data.per_class=100]
    pretrain: [trainer.max_steps=300, trainer.max_epochs=-1, optimizer.lr=1e-3]
    decoder: [trainer.max_steps=300, trainer.max_epochs=-1, optimizer.lr=1e-3]
  # The thesis: ImageNet-initialised ResNet-50 (a local torchvision state dict in
  # NAVLAB_RESNET50; unset: random init), its classifier trained on 140,213 labelled FPV images
  # (here 140,000 frames per split), 1,439 anchors (240 per class). Chosen: one epoch, a GPU,
  # 200 shifted rows per class (the thesis's counts are in the figure, not the text).
  thesis:
    data: [data.frames_per_split=140000]
    shifted: [data.per_class=200]
    pretrain: [encoder=resnet50, "encoder.weights_path=\\${oc.env:NAVLAB_RESNET50,null}",
               trainer=gpu, trainer.max_epochs=1]
    decoder: [trainer=gpu, trainer.max_epochs=1]
