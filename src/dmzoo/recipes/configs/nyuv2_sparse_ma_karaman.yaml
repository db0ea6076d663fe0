# NYUv2 sparse, Ma & Karaman's protocol (the one most later papers report): their h5 files,
# 228x304 centre crop, input = 500 uniformly sampled points of the filled depth, which is also
# the target; the same seeded draw at every evaluation. Not the paper's Table 3 setting
# (nyuv2_sparse samples the real sensor depth instead).
#   dmzoo fit --config nyuv2_sparse_ma_karaman --data.init_args.root /data/nyudepthv2
seed_everything: 0
trainer:
  num_nodes: 1             # machines; data.init_args.batch_size is the global batch over devices x nodes
  sync_batchnorm: true     # on several devices, batch-norm statistics of the global batch
  max_epochs: 100
  default_root_dir: runs/nyuv2_sparse_ma_karaman
  callbacks:
    - class_path: dmzoo.callbacks.BatchNormSchedule
      init_args: {finetune_epochs: 1, mode: authors}
    - class_path: dmzoo.callbacks.ValidationImagePanels
checkpoint:
  monitor: val/rmse
  mode: min
model:
  class_path: dmzoo.module.DepthCompletionSystem
  init_args:
    model: dm_lrn_b4
    loss: pairwise_log_l1
    loss_reduction: pixels
    pretrained: true
    align_median: true
    channels_last: true
data:
  class_path: dmzoo.data.nyuv2.NYUv2DataModule
  init_args:
    root: data/nyudepthv2
    protocol: sparse
    sparse_source: ma_karaman
    emulator: uniform
    emulator_kwargs: {num_points: 500}
    augment: false
    batch_size: 32
    num_workers: 8
