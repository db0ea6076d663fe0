# Fine-tune Prompt Depth Anything (PromptDA, ViT-S) on your own RGB-D frames or capture, the paper's
# self-supervised way without gt/: input = emulated holes in your sensor depth, target = your
# sensor depth. Starts from the PromptDA authors' checkpoint on the Hugging Face hub
# (depth-anything/prompt-depth-anything-vits-hf; needs pip install 'dmzoo[promptda]'). Offline, pass
# a folder saved by save_pretrained or its model.safetensors instead of the tag:
#   dmzoo fit --config folder_finetune_promptda --data.init_args.root my_frames \
#             --model.init_args.model prompt_da_vits --model.init_args.pretrained promptda_vits/
# A capture works with --data.init_args.layout stray or arkitscenes (PromptDA's own input: an
# iPhone's RGB and LiDAR depth), tum, redwood or scannet_sens. For ViT-L use prompt_da_vitl.hf.
#
# The training settings are those PromptDA's authors describe (Lin et al., CVPR 2025, arXiv
# 2412.14015; they have released no training code), by paper section:
# - optimizer AdamW, lr 5e-6 for the ViT backbone and 5e-5 for the other parameters (Sec. 3.4,
#   Training details): lr below is the encoder's, and PromptDA.parameter_groups() gives the decoder
#   (DPT neck, prompt fusion, head) lr x decoder_lr_scale = 5e-5. The paper gives no weight decay:
#   0.01 is that of Depth Anything V2's metric fine-tuning (its metric_depth/train.py), whose model
#   PromptDA starts from, and PyTorch's AdamW default. No schedule is described: the rate is constant.
# - batch 2 on each of 8 GPUs (Sec. 3.4): the global batch 2 frames x 8 accumulated batches = 16 per
#   step, which dmzoo splits over the devices at 2 frames per device at most (8 GPUs: no accumulation).
# - loss L1 on depth (Supp. C.1: ARKitScenes, which like a folder has one depth target and no pseudo
#   ground truth, is trained with L1 only). dmzoo's l1 is in metres. During training the authors
#   normalise the output by the prompt's per-image min-max scaling (Sec. 3.4, Depth normalization),
#   so their L1 likely weighs each frame by 1 / (max - min) of its prompt; dmzoo's does not. The
#   edge-aware loss (Sec. 3.3, Eq. 1: L1 + 0.5 x a gradient loss against Zip-NeRF pseudo ground
#   truth) needs that second target, and dmzoo has no gradient loss: it is not reproduced.
# - input: the frames at their own size (the network's grid is that size rounded to multiples of 14);
#   the authors train on 1440 x 1920 frames with 192 x 256 LiDAR (Supp. A.1, Sec. 4.1).
# - not applicable: the authors' 10K-step warm-up and 200K steps (Sec. 3.4) train from Depth Anything
#   V2's metric model; this fine-tune starts from their finished checkpoint, for max_epochs epochs.
seed_everything: 0
trainer:
  num_nodes: 1             # machines; data.init_args.batch_size is the global batch over devices x nodes
  sync_batchnorm: true     # on several devices, batch-norm statistics of the global batch
  max_epochs: 20
  accumulate_grad_batches: 8
  default_root_dir: runs/folder_finetune_promptda
  callbacks:
    - class_path: dmzoo.callbacks.ValidationImagePanels
checkpoint:
  monitor: val/rmse
  mode: min
model:
  class_path: dmzoo.module.DepthCompletionSystem
  init_args:
    model: prompt_da_vits.hf
    loss: l1
    optimizer: adamw
    lr: 5.0e-6
    weight_decay: 0.01
    pretrained: true
    model_kwargs:
      decoder_lr_scale: 10.0
data:
  class_path: dmzoo.data.folder.RGBDFolderDataModule
  init_args:
    root: my_frames
    emulator: felzenszwalb
    batch_size: 2
    num_workers: 4
