# Paper, Table 1, row "Li et al.": Li et al. 2020 (MSG-CHN) trained on Matterport3D "with their official
# implementations" (the paper, Results). The official training of anglixjtu/msg_chn_wacv20 (workspace/exp_msg_chn):
# masked MSE on each scale (weights 1/1/1 in epochs 1-5, 0.1/0.1/1 in 6-10, then the
# full-resolution output alone), Adam 1e-3 with weight decay 2e-4, the rate halved every 5 epochs (its StepLR steps at the start
# of each epoch: halved after epochs 4, 9, 14, ...),
# batch 16, 50 epochs.
# KITTI-specific settings, adapted (the paper does not say how): the whole 256x320 frame (no KITTI
# crop), no depth cap.
# Output clamp: the main output is clamped to [min_depth, max_depth] metres before its log (the
# KITTI test code of Van Gansbeke et al. clamps at 85 m; indoors no cap: max_depth null).
#   dmzoo fit --config matterport_msg_chn --data.init_args.root /data/matterport
seed_everything: 0
trainer:
  num_nodes: 1             # machines; data.init_args.batch_size is the global batch over devices x nodes
  sync_batchnorm: true     # on several devices, batch-norm statistics of the global batch
  max_epochs: 50
  default_root_dir: runs/matterport_msg_chn
  callbacks:
    - class_path: dmzoo.callbacks.ValidationImagePanels
      init_args: {num_images: 4}
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
checkpoint:
  monitor: val/rmse
  mode: min
  save_last: true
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
  class_path: dmzoo.data.matterport.MatterportDataModule
  init_args:
    root: data/matterport
    image_size: [256, 320]
    input_mode: sensor
    augment: false
    batch_size: 16
    eval_batch_size: 8
    num_workers: 8
