# Paper, Table 3, row "Gansbeke et al.", semi-dense: Van Gansbeke et al. 2019 trained on the raw NYUv2 frames with
# the semi-dense sampling strategy (Felzenszwalb-emulated sensors made from the raw
# depth, which is also the target; tested with the real rawDepths as input), by its official training procedure (the paper, Results: "We use the original training
# procedure for further experiments"). The official training of wvangansbeke/Sparse-Depth-Completion (main.py):
# masked MSE on the fused, local, global and guidance outputs weighted 1 / 0.1 / 0.1 / 0.1,
# Adam 1e-3, ReduceLROnPlateau (factor 0.5, patience 5) on validation RMSE, batch 7, 60 epochs,
# horizontal flips.
# Output clamp: the main output is clamped to [min_depth, max_depth] metres before its log (the
# KITTI test code of Van Gansbeke et al. clamps at 85 m; indoors no cap: max_depth null).
# The official global branch starts from Cityscapes ERFNet weights; they are a KITTI-time
# choice that the paper does not report for Matterport3D, so this run starts at random. Pass the
# official erfnet_pretrained.pth with --model.init_args.pretrained /path/erfnet_pretrained.pth.
#   dmzoo fit --config nyuv2_semi_dense_van_gansbeke2019 --data.init_args.root /data/nyuv2_raw \
#             --data.init_args.labelled_root /data/nyuv2
seed_everything: 0
trainer:
  num_nodes: 1             # machines; data.init_args.batch_size is the global batch over devices x nodes
  sync_batchnorm: true     # on several devices, batch-norm statistics of the global batch
  max_epochs: 60
  default_root_dir: runs/nyuv2_semi_dense_van_gansbeke2019
  callbacks:
    - class_path: dmzoo.callbacks.ValidationImagePanels
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
checkpoint:
  monitor: val/rmse
  mode: min
model:
  class_path: dmzoo.module.DepthCompletionSystem
  init_args:
    model: van_gansbeke2019
    loss: gansbeke_mse
    lr: 1.0e-3
    betas: [0.9, 0.999]
    weight_decay: 0.0
    lr_schedule: plateau
    lr_schedule_kwargs: {mode: min, factor: 0.5, patience: 5}
    pretrained: false
    align_median: false
    model_kwargs: {min_depth: 0.001, max_depth: null}
data:
  class_path: dmzoo.data.nyuv2_raw.NYUv2RawDataModule
  init_args:
    root: data/nyuv2_raw          # the extracted raw scene folders
    labelled_root: data/nyuv2     # nyu_depth_v2_labeled.mat + splits.mat: the test split
    max_time_diff: 0.01
    val_fraction: 0.05
    emulator: felzenszwalb
    augment: {hflip_p: 0.5, brightness: 0.0, contrast: 0.0, saturation: 0.0}
    batch_size: 7
    eval_batch_size: 8
    num_workers: 8
