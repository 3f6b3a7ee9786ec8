name: pose_lite
method: uni6d
seg_checkpoint: /work/main/weights/seg_lite.pth
data:
  path: ../outputs/repro/data
  train_split: train_pbr
  real_split: train_real
  real_share: 1.0
  val_split: test
  obj_ids: []
  min_visib_fract: 0.1
  max_frames: 0
  num_workers: 0
input:
  rgb: true
  depth: true
  uv: true
  xy: true
  nrm: true
  pe: true
  pe_levels: 4
  depth_divisor: 2.0
  fill: multiscale
model:
  backbone: resnet18
  norm: group
  pretrained: ''
  trainable_layers: 5
  fpn_channels: 64
  roi_size: 14
  roi_canonical_scale: 112
  denoiser: true
  denoiser_blocks: 2
  denoiser_channels: 0
  aux_targets:
  - depth
  - xy
  - nrm
  rt_conv_channels: 128
  rt_fc_channels: 512
  rt_head_norm: false
  translation: centroid_residual
  abc: true
  abc_head_layers: 2
  abc_head_channels: 64
  denoising_level: image
detector:
  backbone: resnet18
  norm: group
  pretrained: ''
  min_size: 0
  max_size: 1333
  fpn_channels: 64
  anchor_sizes:
  - 16
  - 32
  - 64
  - 128
  - 256
  rpn_pre_nms_train: 600
  rpn_post_nms_train: 300
  rpn_pre_nms_test: 600
  rpn_post_nms_test: 300
  rpn_batch_size: 128
  box_batch_size: 128
  representation_size: 256
  mask_head_layers: 2
  mask_head_channels: 64
  trainable_layers: 5
  box_detections_per_img: 50
  box_score_thresh: 0.05
instance:
  short_sides:
  - 80
  - 96
  - 112
  test_short_side: 96
  max_long: 160
  expand: 0.3
  apply_mask: true
  mask_jitter_p: 0.75
  mask_jitter_kernels:
  - 3
  - 5
  - 7
aug:
  background_dir: ''
  depth_holes_p: 0.5
  photometric_p: 0.5
loss:
  lambda0_milestones:
  - 500
  - 800
  - 1050
  lambda0_values:
  - 1.0
  - 5.0
  - 10.0
  - 20.0
  lambda_abc: 1.0
  lambda_depth: 1.0
  n_points: 500
  visib_mode: render
  normals: depth
  target_cache: ''
optim:
  optimizer: adamw
  lr: 0.001
  momentum: 0.9
  weight_decay: 0.0001
  batch_size: 4
  epochs: 40
  max_iters: 1200
  warmup: 50
  warmup_factor: 0.001
  milestones:
  - 900
  - 1100
  gamma: 0.1
  grad_clip_norm: 10.0
  backbone_lr_factor: 1.0
train:
  seed: 2
  device: auto
  amp: true
  cpu_bf16: auto
  log_every: 20
  checkpoint_every: 100
  keep_checkpoints: false
  max_bad_steps: 10
  threads: 1
