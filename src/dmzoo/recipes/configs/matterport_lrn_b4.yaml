# Paper, Table 1 ablation: LRN (no decoder modulation, RGB + depth in) with an EfficientNet-B4 encoder (ImageNet weights) on
# Matterport3D (Huang et al. split, 256x320), pairwise log L1 loss, Adam 1e-4 for 100 epochs,
# batch norm fine-tuned in the first epoch only, as the authors' released code runs it (the whole network in
# eval mode afterwards: BatchNormSchedule mode "authors"; mode "paper" fixes batch norm alone), batch 32
# (the authors' configs), no augmentation, losses averaged over every valid pixel of the batch
# (loss_reduction: pixels, the authors' code). docs/reproducing.md lists every setting and its source.
#   dmzoo fit --config matterport_lrn_b4 --data.init_args.root /data/matterport
# Pairwise log L1 is scale invariant: the global scale is pinned by median alignment to the sensor
# at validation, test and prediction (align_median, no ground truth used).
seed_everything: 0
trainer:
  num_nodes: 1             # machines; data.init_args.batch_size is the global batch over devices x nodes
  sync_batchnorm: true     # on several devices, batch-norm statistics of the global batch
  max_epochs: 100
  default_root_dir: runs/matterport_lrn_b4
  callbacks:
    - class_path: dmzoo.callbacks.BatchNormSchedule
      init_args: {finetune_epochs: 1, mode: authors}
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
    model: lrn_b4
    loss: pairwise_log_l1
    loss_reduction: pixels
    lr: 1.0e-4
    betas: [0.9, 0.999]
    weight_decay: 0.0
    pretrained: true
    align_median: true
    channels_last: true
data:
  class_path: dmzoo.data.matterport.MatterportDataModule
  init_args:
    root: data/matterport
    image_size: [256, 320]
    input_mode: sensor
    augment: false
    # The authors' batch: the global batch, split over trainer.devices x trainer.num_nodes (8 per
    # device on 4 GPUs). Where a GPU cannot hold its share, set global_batch.max_per_device (e.g. 8:
    # 4 accumulated batches of 8 on one GPU): the same Adam steps, but batch norm (first epoch) then
    # sees the images of one forward of every device, 8 per device.
    batch_size: 32
    eval_batch_size: 8
    num_workers: 8
