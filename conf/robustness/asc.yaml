# Anchor State Checking (thesis eq. 2.7): each embedding becomes its nearest anchor, the embedding
# of a labelled in-domain frame (navlab.rl.robustness.build_anchors + save_anchors; the thesis
# uses 1439 anchors). Needs env.embedding_stack=1 (extra_keys pass through unchanged).
mode: asc
anchors: ???        # an anchors artifact (save_anchors)
memory: null
rho: 0.8
confidence: cosine
metric: l2          # l2: eq. 2.7's least distance; cosine: greatest cosine similarity (upstream)
frame_key: null
