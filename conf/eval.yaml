# navlab-eval: the BEV world model's evaluation tables for a navlab-pretrain run on data=fpv_bev
# (writes <table>_<split>.json and .md into the eval run directory):
#   table=classes   thesis Fig. 2.5: per road class, the accuracy by nearest ASC anchor, by the
#                   reconstruction's nearest class prototype or the classifier head, and IoU /
#                   MSE / CE of the reconstruction, on a held-out town or the shifted set.
#   table=sequences thesis Fig. 2.6: ACC / MSE / CE over temporal sequences with and without the
#                   robustness modules (ASC, and TSC with sequences.memory=.../memory.pt).
# Compose: navlab-eval run=outputs/pretrain/<run> split=shifted
#          navlab-eval table=sequences run=outputs/pretrain/<run> sequences.memory=.../memory.pt
defaults:
  - hydra: default
  - _self_

task_name: eval
table: classes     # classes | sequences
run: ???           # a navlab-pretrain run directory: encoder.pt, decoder.pt / classifier.pt, anchors.pt
root: ${paths.data_dir}/fpv_bev
train_split: train # class prototypes come from it
split: heldout     # the split scored: heldout, shifted (navlab-data data=fpv_bev_shifted), ...
max_frames: 2000
seed: 0
sequences:
  episodes: 5
  min_frames: 30
  memory: null     # memory.pt (navlab-pretrain objective=mdn_rnn): adds the tsc rows
  rho: 0.8         # TSC's confidence threshold (upstream cosine 0.8)
  confidence: cosine
  corrupt: 0.0     # share of frames replaced by noise (a glitching camera), to see TSC reject them
threads: null
paths:
  data_dir: ${oc.env:NAVLAB_DATA_DIR,data}
  output_dir: ${hydra:runtime.output_dir}
