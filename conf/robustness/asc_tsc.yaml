# ASC then TSC (thesis Fig. 2.4): embeddings and the memory's predictions are both snapped to
# their nearest anchors, and TSC chooses between them (see asc.yaml and tsc.yaml).
mode: asc_tsc
anchors: ???        # an anchors artifact (save_anchors)
memory: ???         # memory.pt of navlab-pretrain objective=mdn_rnn
rho: 0.8
confidence: cosine
metric: l2
frame_key: null
