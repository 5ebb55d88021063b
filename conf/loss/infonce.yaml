# @package objective.criterion
# Thesis eq. 3.2 with cosine similarity; every negative of the batch serves every anchor.
loss: infonce
temperature: 0.1
