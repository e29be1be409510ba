# Cascade stage 3 (fine), retrained with the matching loss (match_weight): +-0.5 deg / +-0.05 m /
# +-1 % intrinsics, starting from the first stage-3 run; not shipped (docs/training/README.md,
# session 2). Data paths are relative to this file: KITTI 2011-09-26 frames 0-39 and six simulated
# drives, seeds 101-106 (every camera and LiDAR preset, moving cars); KITTI frames 40-49 and the
# 2011-09-28 drive are held out for validation. The script that made that run's drives was never
# committed; these commands make drives of that description (in their own folders: sim101-103 of
# configs/stage2_continue.yaml are other drives):
#   camlidar simulate runs/sim/m101 --frames 20 --seed 101 --trajectory turns --moving 2
#   camlidar simulate runs/sim/m102 --frames 20 --seed 102 --trajectory scurve --camera wide --lidar vlp32 --moving 1
#   camlidar simulate runs/sim/m103 --frames 20 --seed 103 --trajectory random --camera pinhole --lidar os128 --moving 3
#   camlidar simulate runs/sim/m104 --frames 20 --seed 104 --trajectory stop-and-go --camera wide --lidar os128 --moving 2
#   camlidar simulate runs/sim/m105 --frames 20 --seed 105 --trajectory turns --camera pinhole --lidar vlp32 --moving 1
#   camlidar simulate runs/sim/m106 --frames 20 --seed 106 --trajectory scurve --moving 3
# then: OMP_NUM_THREADS=1 camlidar train configs/stage3_match.yaml --out runs/cascade/stage3m
name: stage3
stage: 3
seed: 33
perturbation: {rotation_deg: 0.5, translation_m: 0.05, intrinsics_frac: 0.01}
augment: {remap_prob: 0.5, max_radial: 0.25, mirror_prob: 0.5, color_jitter: 0.2, gray_prob: 0.15, crop: [384, 192]}
train_sources:
  - {type: kitti_raw, path: ../../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync, camera: image_02, frames: "0:40"}
  - {type: folder, path: ../runs/sim/m101}
  - {type: folder, path: ../runs/sim/m102}
  - {type: folder, path: ../runs/sim/m103}
  - {type: folder, path: ../runs/sim/m104}
  - {type: folder, path: ../runs/sim/m105}
  - {type: folder, path: ../runs/sim/m106}
val_sources:
  - {type: kitti_raw, path: ../../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync, camera: image_02, frames: "40:50"}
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
