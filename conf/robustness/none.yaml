# No robustness checks: the policy reads the frozen encoder's embeddings as they are.
mode: none
anchors: null
memory: null
rho: 0.8
confidence: cosine
metric: l2
frame_key: null
