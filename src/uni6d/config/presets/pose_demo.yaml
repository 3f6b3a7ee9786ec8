# Step 2 of the full `uni6d demo` (synth preset demo: 600 training frames of lite): the lite
# network and crops (pose_lite.yaml) for 480 batch-4 iterations (~3 epochs) with bf16
# autocast on the CPU, ~7.5 min on 2 cores; λ0 and the lr steps scaled to the shorter run.
name: pose_demo
method: uni6dv2
data: {path: "", train_split: train_pbr, real_split: train_real, real_share: 1.0, val_split: test, min_visib_fract: 0.1}
input: {rgb: true, depth: true, uv: true, xy: true, nrm: true, pe: true, pe_levels: 4, fill: multiscale, depth_divisor: 2.0}
model:
  backbone: resnet18
  norm: group
  fpn_channels: 64
  roi_size: 14
  roi_canonical_scale: 112
  denoiser: true
  denoiser_blocks: 2
  aux_targets: [depth, xy, nrm]
  rt_conv_channels: 128
  rt_fc_channels: 512
  translation: centroid_residual
  abc: true
  abc_head_layers: 2
  abc_head_channels: 64
detector:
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
instance: {short_sides: [80, 96, 112], test_short_side: 96, max_long: 160, expand: 0.3, apply_mask: true, mask_jitter_p: 0.75}
aug: {depth_holes_p: 0.5, photometric_p: 0.5}
loss: {lambda0_milestones: [200, 320, 420], lambda0_values: [1.0, 5.0, 10.0, 20.0], n_points: 500}
optim: {optimizer: adamw, lr: 0.001, weight_decay: 0.0001, batch_size: 4, max_iters: 480, warmup: 30, milestones: [360, 440], grad_clip_norm: 10.0}
train: {seed: 0, device: auto, cpu_bf16: auto, log_every: 20, checkpoint_every: 100, keep_checkpoints: false}
