# Temporal State Checking (thesis eq. 2.8): an embedding is kept when its confidence tau against
# the memory model's prediction reaches rho, else the prediction is used; the prediction also
# stands in for frames that have not arrived (frame_key). Needs env.embedding_stack=1 and the
# previous (v, omega) under the env's "control" observation.
mode: tsc
anchors: null
memory: ???         # memory.pt of navlab-pretrain objective=mdn_rnn
rho: 0.8            # upstream's cosine threshold
confidence: cosine  # cosine: tau = cos(z, z_pred); mse: tau = exp(-mean (z - z_pred)^2)
metric: l2
frame_key: null     # a (B, 1) bool observation "a new camera frame arrived"; null: every step
