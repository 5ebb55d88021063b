# Nature-DQN conv stack for stacked 84x84 greyscale frames (float in [0, 1]).
# layout: nature (32-64-64 filters, valid padding) | vep (upstream RLlib stack 16-32-256,
# "same" padding on the first two convs, an 11x11 last kernel; needs input_size >= 81).
_target_: navlab.encoders.NatureCNN
in_channels: 4
embedding_dim: 512
input_size: 84
layout: nature
