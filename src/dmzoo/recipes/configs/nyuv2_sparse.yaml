# NYUv2 sparse protocol (Ma & Karaman): 228x304 centre crop, input = 500 uniformly sampled
# ground-truth points, the same seeded draw at every evaluation.
#   dmzoo fit --config nyuv2_sparse --data.init_args.root /data/nyudepthv2
seed_everything: 0
trainer:
  max_epochs: 100
  default_root_dir: runs/nyuv2_sparse
  callbacks:
    - class_path: dmzoo.callbacks.BatchNormSchedule
      init_args: {finetune_epochs: 1}
    - class_path: dmzoo.callbacks.ValidationImagePanels
checkpoint:
  monitor: val/rmse
  mode: min
model:
  class_path: dmzoo.module.DepthCompletionSystem
  init_args:
    model: dm_lrn_b4
    loss: pairwise_log_l1
    pretrained: true
    align_median: true
    channels_last: true
data:
  class_path: dmzoo.data.nyuv2.NYUv2DataModule
  init_args:
    root: data/nyudepthv2
    protocol: sparse
    emulator: uniform
    emulator_kwargs: {num_points: 500}
    batch_size: 8
    num_workers: 8
