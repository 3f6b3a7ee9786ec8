# Step 1 of the full `uni6d demo` (synth preset demo: 600 training frames of lite): the lite
# network (ResNet-18 + 64-wide FPN with GroupNorm from random weights, slim heads, 320x240)
# for 480 batch-4 iterations (~3 epochs) with bf16 autocast on the CPU, ~7 min on 2 cores.
name: seg_demo
data:
  path: ""
  train_split: train_pbr
  real_split: train_real
  real_share: 1.0
  val_split: test
  min_visib_fract: 0.1
input: {rgb: true, depth: true, uv: false, fill: multiscale, depth_divisor: 2.0}
model:
  backbone: resnet18
  norm: group
  min_size: 0
  fpn_channels: 64
  anchor_sizes: [16, 32, 64, 128, 256]
  rpn_pre_nms_train: 600
  rpn_post_nms_train: 300
  rpn_pre_nms_test: 600
  rpn_post_nms_test: 300
  rpn_batch_size: 128
  box_batch_size: 128
  representation_size: 256
  mask_head_layers: 2
  mask_head_channels: 64
  box_detections_per_img: 50
aug: {short_sides: [200, 240, 280], max_long: 400, crop_p: 0.3, depth_holes_p: 0.5, photometric_p: 0.5}
optim: {lr: 0.02, batch_size: 4, max_iters: 480, warmup: 50, milestones: [360, 435], grad_clip_norm: 10.0}
train: {seed: 0, device: auto, cpu_bf16: auto, log_every: 20, checkpoint_every: 100, keep_checkpoints: false}
