# Cascade stage 3 (fine): +-0.5 deg / +-0.05 m / +-1 % intrinsics; starts from stage 2.
# Data paths are relative to this file; here they point at the shared KITTI samples
# (frames 0-39 train; 40-49 and the 2011-09-28 frames are held out). Replace them with
# full KITTI raw / odometry drives or `camlidar simulate` outputs for a real training run.
name: stage3
stage: 3
seed: 3
perturbation: {rotation_deg: 0.5, translation_m: 0.05, intrinsics_frac: 0.01}
augment: {remap_prob: 0.5, max_radial: 0.25, mirror_prob: 0.5, color_jitter: 0.2, gray_prob: 0.15, crop: [384, 192]}
train_sources:
  - {type: kitti_raw, path: ../../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync, camera: image_02, frames: "0:40"}
val_sources:
  - {type: kitti_raw, path: ../../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync, camera: image_02, frames: "40:50"}
  - {type: kitti_raw, path: ../../shared/data/kitti_raw_0928, camera: image_00}
steps: 1300
batch_size: 4
lr: 0.0002
init_from: ../runs/cascade/stage2/best.pt
train_iters: 4
model: {iters: 4}  # inference iterations = training iterations (more hurt a briefly trained net)
val_every: 150
val_samples: 8
checkpoint_every: 100
num_workers: 1
threads: 1
