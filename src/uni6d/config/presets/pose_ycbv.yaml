# Step 2, the paper's YCB-Video setting (SPEC §2.3, §2.4): ResNet-50 + FPN over all 27 input
# channels, image-level crops of short side {180, 200, 224, 250, 270} (224 at test), absolute
# translation, λ0 1/5/10/20 at epochs 15/25/35 (supplement), SGD lr 0.005, warm-up 4 epochs,
# steps at 15/25/35 of 40. Give --data /path/to/bop/ycbv and, for the test pipeline,
# --seg-checkpoint; ImageNet/COCO weights with --set model.pretrained=/path/to/weights.pth.
# --method uni6d: the one-network Uni6D baseline with the detector section (Mask R-CNN R50-FPN).
name: pose_ycbv
method: uni6dv2
data: {path: "", train_split: train_pbr, real_split: train_real, real_share: 1.0, val_split: test, min_visib_fract: 0.1, num_workers: 4}
input: {rgb: true, depth: true, uv: true, xy: true, nrm: true, pe: true, pe_levels: 4, fill: multiscale, depth_divisor: 2.0}
model: {backbone: resnet50, norm: batch, fpn_channels: 256, roi_size: 14, denoiser: true, aux_targets: [depth, xy, nrm], translation: absolute}
detector: {backbone: resnet50, norm: batch, min_size: 0, max_size: 1333}
instance: {short_sides: [180, 200, 224, 250, 270], test_short_side: 224, max_long: 360, expand: 0.3, apply_mask: true, mask_jitter_p: 0.75}
aug: {depth_holes_p: 0.0, photometric_p: 0.0}
loss: {lambda0_milestones: [15, 25, 35], lambda0_values: [1.0, 5.0, 10.0, 20.0], n_points: 500, visib_mode: dataset}
optim: {lr: 0.005, momentum: 0.9, weight_decay: 0.0001, batch_size: 4, epochs: 40, warmup: 4, milestones: [15, 25, 35]}
train: {seed: 0, device: auto, amp: true, log_every: 50}
