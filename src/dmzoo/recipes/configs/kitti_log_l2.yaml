# Paper, KITTI depth completion: log L2 loss (best outdoors), bottom crop 256x1216 with horizontal
# flip for training, full 352x1216 frames of val_selection_cropped for evaluation (devkit metrics).
#   dmzoo fit --config kitti_log_l2 --data.init_args.root /data/kitti_depth \
#             --data.init_args.raw_root /data/kitti_raw
seed_everything: 0
trainer:
  num_nodes: 1             # machines; data.init_args.batch_size is the global batch over devices x nodes
  sync_batchnorm: true     # on several devices, batch-norm statistics of the global batch
  max_epochs: 100
  default_root_dir: runs/kitti_log_l2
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
    loss: log_l2
    loss_reduction: pixels
    pretrained: true
    metrics: kitti
    channels_last: true
data:
  class_path: dmzoo.data.kitti.KittiDepthCompletionDataModule
  init_args:
    root: data/kitti_depth
    train_crop: [256, 1216]
    crop_anchor: bottom
    batch_size: 4
    eval_batch_size: 1
    num_workers: 8
