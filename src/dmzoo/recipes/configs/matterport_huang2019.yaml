# Paper, Tables 1 and 2, row "Huang et al.": Huang et al. 2019's gated-convolution network on
# Matterport3D. The paper quotes Huang et al.'s own figures (their official pretrained model); this
# config trains it the official way of patrickwu2/Depth-Completion (the boundary-consistency config):
# L1 on the depth plus the L1 of a training-only boundary UNet against Sobel edges of the ground truth
# (both over every pixel), Adam 1e-4 for both networks, batch 2, 100 epochs, no augmentation. The
# input is the official 9 channels: RGB, depth, Zhang & Funkhouser's estimated normals and occlusion
# boundaries (the release's estimate_normal/ and estimate_boundary/ PNGs: data guidance: true) and
# the mask. The Sobel edge target is dmzoo's (the official code reads precomputed sobel_edge PNGs
# whose making it does not include; dmzoo.losses.huang).
# Output clamp: the depth is clamped to [min_depth, max_depth] metres before its log (no cap indoors).
#   dmzoo fit --config matterport_huang2019 --data.init_args.root /data/matterport
seed_everything: 0
trainer:
  num_nodes: 1             # machines; data.init_args.batch_size is the global batch over devices x nodes
  sync_batchnorm: true     # on several devices, batch-norm statistics of the global batch
  max_epochs: 100
  default_root_dir: runs/matterport_huang2019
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
    model: huang2019
    loss: huang_boundary_consistency
    lr: 1.0e-4
    betas: [0.9, 0.999]
    weight_decay: 0.0
    pretrained: false
    align_median: false
    model_kwargs: {min_depth: 0.001, max_depth: null, missing_guidance: error}
data:
  class_path: dmzoo.data.matterport.MatterportDataModule
  init_args:
    root: data/matterport
    image_size: [256, 320]
    input_mode: sensor
    guidance: true
    augment: false
    batch_size: 2
    eval_batch_size: 8
    num_workers: 8
