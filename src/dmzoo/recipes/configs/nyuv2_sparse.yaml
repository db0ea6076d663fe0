# Paper, Table 3 (NYUv2, sparse, 500 points): "pseudo-sensor data is directly sampled from real
# sensor data" with no densified target. Train on the same raw video frames as the semi-dense run
# with 500 uniformly sampled points of the raw depth as input and the raw depth as target; test on
# the 654 labelled test frames with 500 seeded points of rawDepths as input and the filled depths
# as ground truth. Ma & Karaman's protocol (points and target from the filled h5 depth), which
# most later papers report, is the config nyuv2_sparse_ma_karaman.
#   dmzoo fit --config nyuv2_sparse --data.init_args.root /data/nyuv2_raw \
#             --data.init_args.labelled_root /data/nyuv2
seed_everything: 0
trainer:
  num_nodes: 1             # machines; data.init_args.batch_size is the global batch over devices x nodes
  sync_batchnorm: true     # on several devices, batch-norm statistics of the global batch
  max_epochs: 100
  default_root_dir: runs/nyuv2_sparse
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
    root: data/nyuv2_raw
    labelled_root: data/nyuv2
    max_time_diff: 0.01
    val_fraction: 0.05
    eval_input_mode: emulate_from_sensor_with_gt
    emulator: uniform
    emulator_kwargs: {num_points: 500}
    augment: false
    batch_size: 32
    eval_batch_size: 8
    num_workers: 8
