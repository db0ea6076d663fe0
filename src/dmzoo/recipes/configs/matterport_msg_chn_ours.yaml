# Paper, Table 1, row "Li et al. (ours)": Li et al. 2020 (MSG-CHN) trained with the DM-LRN pipeline: the
# config matterport_dm_lrn_b4 with the model swapped. Pairwise log L1 (median-aligned to the sensor at
# evaluation), Adam 1e-4 for 100 epochs, batch 32, batch norm fine-tuned in the first epoch only (then
# the network in eval mode, as the authors' loop runs it), losses over every valid pixel of the batch,
# real sensor depth in. No ImageNet start: the network has no ImageNet encoder.
# Output clamp: the main output is clamped to [min_depth, max_depth] metres before its log (the
# KITTI test code of Van Gansbeke et al. clamps at 85 m; indoors no cap: max_depth null).
#   dmzoo fit --config matterport_msg_chn_ours --data.init_args.root /data/matterport
seed_everything: 0
trainer:
  num_nodes: 1             # machines; data.init_args.batch_size is the global batch over devices x nodes
  sync_batchnorm: true     # on several devices, batch-norm statistics of the global batch
  max_epochs: 100
  default_root_dir: runs/matterport_msg_chn_ours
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
    model: msg_chn
    loss: pairwise_log_l1
    loss_reduction: pixels
    lr: 1.0e-4
    betas: [0.9, 0.999]
    weight_decay: 0.0
    pretrained: false
    align_median: true
    model_kwargs: {min_depth: 0.001, max_depth: null}
data:
  class_path: dmzoo.data.matterport.MatterportDataModule
  init_args:
    root: data/matterport
    image_size: [256, 320]
    input_mode: sensor
    augment: false
    batch_size: 32
    eval_batch_size: 8
    num_workers: 8
