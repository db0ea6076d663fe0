# Paper, Table 3, row "Huang et al.", semi-dense: Huang et al. 2019 trained on the raw NYUv2 frames
# with the semi-dense sampling strategy (Felzenszwalb-emulated sensors made from the raw depth, which
# is also the target; tested with the real rawDepths as input), by its official training procedure
# (the paper, Results: "We use the original training procedure for further experiments"): L1 plus
# the boundary-consistency term of a training-only UNet, Adam 1e-4 for both networks, batch 2, 100
# epochs. NYUv2 has no estimated normals or boundaries: the network receives zeros for them
# (missing_guidance: zeros, an adaptation of its input that dmzoo chose and warns about; the paper
# does not say what it fed).
# Output clamp: the depth is clamped to [min_depth, max_depth] metres before its log (no cap indoors).
#   dmzoo fit --config nyuv2_semi_dense_huang2019 --data.init_args.root /data/nyuv2_raw \
#             --data.init_args.labelled_root /data/nyuv2
seed_everything: 0
trainer:
  num_nodes: 1             # machines; data.init_args.batch_size is the global batch over devices x nodes
  sync_batchnorm: true     # on several devices, batch-norm statistics of the global batch
  max_epochs: 100
  default_root_dir: runs/nyuv2_semi_dense_huang2019
  callbacks:
    - class_path: dmzoo.callbacks.ValidationImagePanels
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
checkpoint:
  monitor: val/rmse
  mode: min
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
    model_kwargs: {min_depth: 0.001, max_depth: null, missing_guidance: zeros}
data:
  class_path: dmzoo.data.nyuv2_raw.NYUv2RawDataModule
  init_args:
    root: data/nyuv2_raw          # the extracted raw scene folders
    labelled_root: data/nyuv2     # nyu_depth_v2_labeled.mat + splits.mat: the test split
    max_time_diff: 0.01
    val_fraction: 0.05
    emulator: felzenszwalb
    augment: false
    batch_size: 2
    eval_batch_size: 8
    num_workers: 8
