# Paper, Table 3 (NYUv2, semi-dense): train on the raw video frames (depth and colour within 0.01 s,
# registered onto the colour camera, cropped 45/15/45/40 px and resized to 256x320) with emulated
# sensors made from the raw depth, which is also the target (no ground truth needed); test on the
# 654 labelled test frames with the real rawDepths as input and the filled depths as ground truth.
# The corruption follows the paper's text (Felzenszwalb segments); the authors' released code has
# another one, selectable with --data.init_args.emulator blurred_noise
# --data.init_args.emulator_kwargs '{seeding: frame_index}' (docs/reproducing.md).
#   dmzoo fit --config nyuv2_semi_dense --data.init_args.root /data/nyuv2_raw \
#             --data.init_args.labelled_root /data/nyuv2
seed_everything: 0
trainer:
  num_nodes: 1             # machines; data.init_args.batch_size is the global batch over devices x nodes
  sync_batchnorm: true     # on several devices, batch-norm statistics of the global batch
  max_epochs: 100
  default_root_dir: runs/nyuv2_semi_dense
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
  class_path: dmzoo.data.nyuv2_raw.NYUv2RawDataModule
  init_args:
    root: data/nyuv2_raw          # the extracted raw scene folders
    labelled_root: data/nyuv2     # nyu_depth_v2_labeled.mat + splits.mat: the test split
    max_time_diff: 0.01
    val_fraction: 0.05
    emulator: felzenszwalb
    augment: false
    batch_size: 32
    eval_batch_size: 8
    num_workers: 8
