# Paper, Table 3, row "Li et al.", sparse: Li et al. 2020 (MSG-CHN) trained on the raw NYUv2 frames with
# 500 uniformly sampled points of the raw depth (tested with 500 seeded points of
# rawDepths), by its official training procedure (the paper, Results: "We use the original training
# procedure for further experiments"). The official training of anglixjtu/msg_chn_wacv20 (workspace/exp_msg_chn):
# masked MSE on each scale (weights 1/1/1 in epochs 1-5, 0.1/0.1/1 in 6-10, then the
# full-resolution output alone), Adam 1e-3 with weight decay 2e-4, the rate halved every 5 epochs (its StepLR steps at the start
# of each epoch: halved after epochs 4, 9, 14, ...),
# batch 16, 50 epochs.
# Output clamp: the main output is clamped to [min_depth, max_depth] metres before its log (the
# KITTI test code of Van Gansbeke et al. clamps at 85 m; indoors no cap: max_depth null).
#   dmzoo fit --config nyuv2_sparse_msg_chn --data.init_args.root /data/nyuv2_raw \
#             --data.init_args.labelled_root /data/nyuv2
seed_everything: 0
trainer:
  num_nodes: 1             # machines; data.init_args.batch_size is the global batch over devices x nodes
  sync_batchnorm: true     # on several devices, batch-norm statistics of the global batch
  max_epochs: 50
  default_root_dir: runs/nyuv2_sparse_msg_chn
  callbacks:
    - class_path: dmzoo.callbacks.ValidationImagePanels
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
checkpoint:
  monitor: val/rmse
  mode: min
model:
  class_path: dmzoo.module.DepthCompletionSystem
  init_args:
    model: msg_chn
    loss: msg_chn_mse
    lr: 1.0e-3
    betas: [0.9, 0.999]
    weight_decay: 2.0e-4
    lr_schedule: multistep
    lr_schedule_kwargs: {milestones: [4, 9, 14, 19, 24, 29, 34, 39, 44, 49], gamma: 0.5}
    pretrained: false
    align_median: false
    model_kwargs: {min_depth: 0.001, max_depth: null}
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
    batch_size: 16
    eval_batch_size: 8
    num_workers: 8
