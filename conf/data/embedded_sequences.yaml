# FPV/BEV recordings (data=fpv_bev) embedded once by a frozen encoder, served as windows of
# seq_len one-step predictions (z_t, a_t) -> z_{t+1} inside an episode: the memory model's data
# (objective=mdn_rnn). Embeddings are cached under cache_dir, keyed by dataset and encoder.
root: ${paths.data_dir}/fpv_bev
encoder_artifact: ???   # an encoder.pt of navlab-pretrain (e.g. objective=bev_cr)
splits: [train]
channels: 3             # the FPV's; navlab-pretrain sizes encoder.in_channels from it
datamodule:
  _target_: datamodules.embedded_sequences.EmbeddedSequenceDataModule
  root: ${..root}
  encoder_artifact: ${..encoder_artifact}
  splits: ${..splits}
  seq_len: 32
  batch_size: 16
  val_fraction: 0.1
  seed: ${seed}
  batches_per_epoch: null
  val_batches: 4
  embed_batch_size: 256
  cache_dir: ${paths.data_dir}/embedding_cache
