# @package objective.criterion
# Thesis eq. 3.1: max(||za - zp||^2 - ||za - zn||^2 + margin, 0); with VEP's value groups also
# every cross-task pairing of eq. 3.4.
loss: triplet
