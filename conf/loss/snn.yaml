# @package objective.criterion
# Soft-nearest-neighbour loss (Frosst et al. 2019): InfoNCE with many positives per class.
loss: snn
temperature: 1.0
