# Cascade stage 1 (coarse): +-10 deg / +-0.5 m / +-10 % intrinsics.
# Data paths are relative to this file; here they point at the shared KITTI samples
# (frames 0-39 train; 40-49 and the 2011-09-28 frames are held out). Replace them with
# full KITTI raw / odometry drives or `camlidar simulate` outputs for a real training run.
name: stage1
stage: 1
seed: 1
perturbation: {rotation_deg: 10.0, translation_m: 0.5, intrinsics_frac: 0.10}
augment: {remap_prob: 0.5, max_radial: 0.25, mirror_prob: 0.5, color_jitter: 0.2, gray_prob: 0.15, crop: [384, 192]}
train_sources:
  - {type: kitti_raw, path: ../../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync, camera: image_02, frames: "0:40"}
val_sources:
  - {type: kitti_raw, path: ../../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync, camera: image_02, frames: "40:50"}
  - {type: kitti_raw, path: ../../shared/data/kitti_raw_0928, camera: image_00}
steps: 900
batch_size: 4
lr: 0.0004
train_iters: 4
val_every: 150
val_samples: 8
checkpoint_every: 100
num_workers: 1
threads: 1
