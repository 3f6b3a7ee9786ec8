# Step 2, tiny: a few generated frames (uni6d synth --preset tiny) when --data is not given;
# under 2 minutes on 2 CPU cores with either method. For tests, CI and the demo's quick mode.
# --method uni6d trains the one-network baseline with the `detector` section below.
name: pose_tiny
method: uni6dv2
data: {path: "", train_split: train_pbr, real_split: train_real, real_share: 1.0, val_split: test, min_visib_fract: 0.1}
input: {rgb: true, depth: true, uv: true, xy: true, nrm: true, pe: true, pe_levels: 4, fill: multiscale, depth_divisor: 2.0}
model:
  backbone: resnet18
  norm: group
  fpn_channels: 32
  roi_size: 7
  roi_canonical_scale: 112
  denoiser: true
  denoiser_blocks: 2
  aux_targets: [depth, xy, nrm]
  rt_conv_channels: 32
  rt_fc_channels: 128
  translation: centroid_residual
  abc: true
  abc_head_layers: 1
  abc_head_channels: 32
detector:
  backbone: resnet18
  norm: group
  min_size: 0
  fpn_channels: 32
  anchor_sizes: [16, 32, 64, 128, 256]
  rpn_pre_nms_train: 300
  rpn_post_nms_train: 150
  rpn_pre_nms_test: 300
  rpn_post_nms_test: 100
  rpn_batch_size: 64
  box_batch_size: 64
  representation_size: 128
  mask_head_layers: 1
  mask_head_channels: 32
  box_detections_per_img: 30
instance: {short_sides: [64, 80], test_short_side: 72, max_long: 128, expand: 0.3, apply_mask: true, mask_jitter_p: 0.75}
aug: {depth_holes_p: 0.5, photometric_p: 0.5}
loss: {lambda0_milestones: [10], lambda0_values: [1.0, 5.0], n_points: 200}
optim: {lr: 0.01, batch_size: 2, max_iters: 20, warmup: 4, milestones: [16], grad_clip_norm: 10.0}
train: {seed: 0, device: cpu, log_every: 2, checkpoint_every: 10}
