# The demo (python -m dmzoo.demo, make demo): DM-LRN-B0 from scratch on the embedded Middlebury
# "Motorcycle" sample, a fixed number of steps (one epoch of samples_per_epoch / batch_size steps,
# validated at its end) with a one-cycle learning rate peaking at 1e-3 and gradients clipped to
# norm 1 (a 3e-3 peak diverged for ~100 steps and ended ~3x worse in the holes); predictions are
# median-aligned to the sensor, which uses no ground truth. About 5 minutes on an idle 2-core CPU.
#   dmzoo fit --config demo
seed_everything: 0
trainer:
  num_nodes: 1             # machines; data.init_args.batch_size is the global batch over devices x nodes
  sync_batchnorm: true     # on several devices, batch-norm statistics of the global batch
  accelerator: cpu
  devices: 1
  max_epochs: 1
  default_root_dir: demo_out
  log_every_n_steps: 10
  gradient_clip_val: 1.0
  num_sanity_val_steps: 0
  enable_model_summary: false
  callbacks:
    - class_path: dmzoo.callbacks.BatchNormSchedule
      init_args: {finetune_epochs: 1}   # the whole run is the first epoch: batch norm trains throughout
    - class_path: dmzoo.callbacks.OneCycleSchedule
      init_args: {max_lr: 1.0e-3}
checkpoint:
  save_last: true
model:
  class_path: dmzoo.module.DepthCompletionSystem
  init_args:
    model: dm_lrn_b0
    loss: log_l1
    lr: 1.0e-3
    channels_last: true
    align_median: true
data:
  class_path: dmzoo.data.sample.MotorcycleDataModule
  init_args:
    crop_size: [128, 160]
    batch_size: 4
    samples_per_epoch: 2000      # 500 steps of batch 4
    num_workers: 1               # emulates the next sensor input while the model trains
    eval_views: 4
