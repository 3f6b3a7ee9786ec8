name: seg_lite
data:
  path: ../outputs/repro/data
  train_split: train_pbr
  real_split: train_real
  real_share: 0.01
  val_split: test
  obj_ids: []
  min_visib_fract: 0.1
  max_frames: 0
  num_workers: 0
input:
  rgb: true
  depth: true
  uv: false
  xy: false
  nrm: false
  pe: false
  pe_levels: 4
  depth_divisor: 2.0
  fill: multiscale
model:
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
aug:
  short_sides:
  - 200
  - 240
  - 280
  max_long: 400
  crop_p: 0.3
  background_dir: ''
  depth_holes_p: 0.5
  photometric_p: 0.5
optim:
  optimizer: sgd
  lr: 0.02
  momentum: 0.9
  weight_decay: 0.0001
  batch_size: 4
  epochs: 40
  max_iters: 1600
  warmup: 100
  warmup_factor: 0.001
  milestones:
  - 1200
  - 1450
  gamma: 0.1
  grad_clip_norm: 10.0
  backbone_lr_factor: 1.0
train:
  seed: 0
  device: auto
  amp: true
  cpu_bf16: auto
  log_every: 20
  checkpoint_every: 100
  keep_checkpoints: false
  max_bad_steps: 10
  threads: 1
