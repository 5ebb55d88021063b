# An earlier run's encoder.pt, loaded frozen (navlab-pretrain objective=bev_decoder: the thesis's
# decoder-only fit for encoders without a BEV decoder, e.g. TCN, Random or CLIP-RN50). The run's
# encoder node becomes the artifact's own config, and its encoder.pt the same weights.
#   navlab-pretrain objective=bev_decoder data=fpv_bev encoder=artifact encoder.artifact=.../encoder.pt
artifact: ???
