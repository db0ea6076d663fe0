# The embedded Middlebury "Motorcycle" sample: a real RGB image with real dense depth, offline.
# Small enough to run on a laptop CPU in a minute (and in the test suite):
#   dmzoo fit --config sample
seed_everything: 0
trainer:
  num_nodes: 1             # machines; data.init_args.batch_size is the global batch over devices x nodes
  sync_batchnorm: true     # on several devices, batch-norm statistics of the global batch
  accelerator: cpu
  max_epochs: 2
  default_root_dir: runs/sample
  log_every_n_steps: 1
  num_sanity_val_steps: 0
  enable_model_summary: false
  callbacks:
    - class_path: dmzoo.callbacks.BatchNormSchedule
      init_args: {finetune_epochs: 1}
    - class_path: dmzoo.callbacks.ValidationImagePanels
      init_args: {num_images: 1}
checkpoint:
  save_last: true
model:
  class_path: dmzoo.module.DepthCompletionSystem
  init_args:
    model: lrn_b0
    loss: log_l1
    lr: 1.0e-3
data:
  class_path: dmzoo.data.sample.MotorcycleDataModule
  init_args:
    crop_size: [64, 80]
    batch_size: 2
    samples_per_epoch: 4
    eval_views: 1
    emulator: uniform
    emulator_kwargs: {num_points: 500}
