# @package objective.criterion
# Margin contrastive loss over all pairs (positives pulled within pos_margin, negatives pushed
# past neg_margin); value groups share a class. Upstream VEP's default.
loss: contrastive
pos_margin: 0.0
neg_margin: 1.0
