# Paper, NYUv2 semi-dense protocol: crop 45/15/45/40 px, resize to 256x320; train on emulated
# sensors made from the real raw depth (the raw depth is the target, no ground truth needed),
# test with the real rawDepths as input and the filled depths as ground truth.
#   dmzoo fit --config nyuv2_semi_dense --data.init_args.root /data/nyuv2
seed_everything: 0
trainer:
  max_epochs: 100
  default_root_dir: runs/nyuv2_semi_dense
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
    root: data/nyuv2
    protocol: semi_dense
    emulator: felzenszwalb
    batch_size: 8
    num_workers: 8
