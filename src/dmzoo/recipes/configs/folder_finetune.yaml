# Fine-tune a trained DM-LRN on your own RGB-D frames (<root>/rgb, <root>/depth, optional <root>/gt).
# Without gt/ it trains the paper's way: input = emulated holes in your sensor depth, target = your
# sensor depth. It starts from the authors' Matterport3D-trained DM-LRN-B4 (weights only: a new
# optimizer, epoch 0), downloaded once into the torch hub cache. Offline, or from weights of your
# own, pass the file instead (the authors' dm-lrn_b4.pth or any dmzoo checkpoint):
#   dmzoo fit --config folder_finetune --data.init_args.root my_frames \
#             --model.init_args.model dm_lrn_b4 --model.init_args.init_weights dm-lrn_b4.pth
# A recorder's capture folder works the same way with --data.init_args.layout tum, redwood, stray,
# arkitscenes or scannet_sens (see dmzoo.data.layouts); add --data.init_args.stride 5 for long ones.
seed_everything: 0
trainer:
  num_nodes: 1             # machines; data.init_args.batch_size is the global batch over devices x nodes
  sync_batchnorm: true     # on several devices, batch-norm statistics of the global batch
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
  class_path: dmzoo.module.DepthCompletionSystem
  init_args:
    model: dm_lrn_b4.mp3d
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
