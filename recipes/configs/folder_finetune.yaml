# Fine-tune a trained DM-LRN on your own RGB-D frames (<root>/rgb, <root>/depth, optional <root>/gt).
# Without gt/ it trains the paper's way: input = emulated holes in your sensor depth, target = your
# sensor depth. Start from a checkpoint's weights with
#   dmzoo fit --config recipes/configs/folder_finetune.yaml --data.init_args.root my_frames \
#             --model.init_args.pretrained false --ckpt_path <trained.ckpt>
# (--ckpt_path also restores the optimizer and epoch: raise max_epochs above the checkpoint's. It
# restores the checkpoint's model settings too, so a setting below that differs from the
# checkpoint's, such as lr, is an error: remove it from this file for such a run.)
seed_everything: 0
trainer:
  max_epochs: 20
  default_root_dir: runs/folder_finetune
  callbacks:
    - class_path: dmzoo.callbacks.BatchNormSchedule
      init_args: {finetune_epochs: 1}
    - class_path: dmzoo.callbacks.ValidationImagePanels
checkpoint:
  monitor: val/rmse
  mode: min
model:
  class_path: dmzoo.module.DepthCompletionModule
  init_args:
    model: dm_lrn_b4
    loss: pairwise_log_l1
    lr: 1.0e-5
    pretrained: true
    align_median: true
data:
  class_path: dmzoo.data.folder.RGBDFolderDataModule
  init_args:
    root: my_frames
    # depth_scale: 1000.0   # default: integer files in millimetres, float .tif/.npy in metres
    emulator: felzenszwalb
    batch_size: 4
    num_workers: 4
