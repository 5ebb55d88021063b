# @package objective.criterion
# Thesis eq. 3.1: max(||za - zp||^2 - ||za - zn||^2 + margin, 0).
loss: triplet
