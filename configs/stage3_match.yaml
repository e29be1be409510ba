# Cascade stage 3 (fine), retrained with the matching loss (match_weight): +-0.5 deg / +-0.05 m /
# +-1 % intrinsics, starting from the first stage-3 run. Data paths are relative to this file:
# KITTI 2011-09-26 frames 0-39 and six simulated drives (make them with runs/sim/make.sh, seeds
# 101-106: all camera and LiDAR presets, moving cars); KITTI frames 40-49 and the 2011-09-28
# drive are held out for validation.
#   OMP_NUM_THREADS=1 camlidar train configs/stage3_match.yaml --out runs/cascade/stage3m
name: stage3
stage: 3
seed: 33
perturbation: {rotation_deg: 0.5, translation_m: 0.05, intrinsics_frac: 0.01}
augment: {remap_prob: 0.5, max_radial: 0.25, mirror_prob: 0.5, color_jitter: 0.2, gray_prob: 0.15, crop: [384, 192]}
train_sources:
  - {type: kitti_raw, path: ../../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync, camera: image_02, frames: "0-39"}
  - {type: folder, path: ../runs/sim/sim101}
  - {type: folder, path: ../runs/sim/sim102}
  - {type: folder, path: ../runs/sim/sim103}
  - {type: folder, path: ../runs/sim/sim104}
  - {type: folder, path: ../runs/sim/sim105}
  - {type: folder, path: ../runs/sim/sim106}
val_sources:
  - {type: kitti_raw, path: ../../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync, camera: image_02, frames: "40-49"}
  - {type: kitti_raw, path: ../../shared/data/kitti_raw_0928, camera: image_00}
steps: 5000
batch_size: 4
lr: 0.0005
match_weight: 1.0
init_from: ../src/camlidar/weights/stage3.pt  # the first stage-3 run (commit bbb6e79)
train_iters: 4
model: {iters: 4}
val_every: 500
val_samples: 8
checkpoint_every: 250
num_workers: 1
threads: 1
