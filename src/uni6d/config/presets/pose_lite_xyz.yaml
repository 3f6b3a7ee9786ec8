# Step 2 on the synthetic lite benchmark, with rotation from the XYZ rotation branch [ours, issue 23]:
# the pose_lite network (ResNet-18 + 64-wide FPN, GroupNorm, slim heads, 80-112 px crops) whose
# rotation comes from a small CNN on each crop's centred, masked XYZ (model.rotation: xyz_branch;
# the RT head keeps the translation). The branch learns rotation from ~10^6 fresh views, which the
# scene crops cannot give on a CPU budget, so it is pre-trained first on crop-resolution depth
# renders of the CAD models (~100-140 views/s per core; xyz_pretrain, render, instance sections):
#
#   uni6d train --step xyz  --config lite_xyz --data DATA --out runs/xyz
#   uni6d train --step pose --config lite_xyz --data DATA --out runs/pose --set model.xyz_init=runs/xyz/final.pth
#
# (or, without the second run, benchmarks/study/attach_xyz.py grafts the branch onto a trained
# pose_lite network). The curve of views against rotation error: docs/benchmarks.md.
name: pose_lite_xyz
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
  rotation: xyz_branch
  xyz_size: 64
  xyz_channels: [32, 64, 128, 256]
  xyz_fc_channels: 256
  xyz_scale_m: 0.1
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
# every view a uniform rotation: the lite scenes are piles, where 0-15 % of the instances stand upright
# (docs/benchmarks.md, "Where the scene rotations lie"); upright views matched almost none of them
render: {tabletop_p: 0.0, tilt_deg: 10.0, elevation_deg: [25.0, 80.0], distance_m: [0.45, 0.85], occluder_p: 0.5, min_visib_fract: 0.3, sensor_noise: true}
# the branch's pre-training in one run, as the published branch was trained in five warm-started
# ones (docs/benchmarks.md): 1,497,600 views, the objects with listed symmetries drawn a quarter as
# often, renders only for the first 50 epochs (1,280,000 views), then half of the views crops of
# the training frames; the rate 1e-3, 3e-4 from step 10000, 9e-5 from step 22400. ~3.5 h on 2 cores
xyz_pretrain:
  max_iters: 23400
  batch_size: 64
  lr: 0.001
  weight_decay: 0.0001
  warmup: 200
  milestones: [10000, 22400]
  gamma: 0.3
  views_per_epoch: 25600
  eval_views: 700
  num_workers: 2
  symmetric_weight: 0.25
  scene_share: 0.5
  scene_from_epoch: 50
aug: {depth_holes_p: 0.5, photometric_p: 0.5}
loss: {lambda0_milestones: [500, 800, 1050], lambda0_values: [1.0, 5.0, 10.0, 20.0], n_points: 500}
optim: {optimizer: adamw, lr: 0.001, weight_decay: 0.0001, batch_size: 4, max_iters: 1200, warmup: 50, milestones: [900, 1100], grad_clip_norm: 10.0}
train: {seed: 0, device: auto, log_every: 20, checkpoint_every: 100}
