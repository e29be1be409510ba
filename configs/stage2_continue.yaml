# Stage 2, continued (the shipped stage2.pt): starts from the first stage-2 run and adds three
# simulated drives. Make them first (paths relative to this file):
#   camlidar simulate runs/sim/sim101 --frames 16 --seed 101 --trajectory turns
#   camlidar simulate runs/sim/sim102 --frames 16 --seed 102 --trajectory scurve
#   camlidar simulate runs/sim/sim103 --frames 16 --seed 103 --trajectory random --camera wide
# then: OMP_NUM_THREADS=1 camlidar train configs/stage2_continue.yaml --out runs/cascade/stage2b
name: stage2
stage: 2
seed: 22
perturbation: {rotation_deg: 2.0, translation_m: 0.2, intrinsics_frac: 0.03}
augment: {remap_prob: 0.5, max_radial: 0.25, mirror_prob: 0.5, color_jitter: 0.2, gray_prob: 0.15, crop: [384, 192]}
train_sources:
  - {type: kitti_raw, path: ../../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync, camera: image_02, frames: "0:40"}
  - {type: folder, path: ../runs/sim/sim101}
  - {type: folder, path: ../runs/sim/sim102}
  - {type: folder, path: ../runs/sim/sim103}
val_sources:
  - {type: kitti_raw, path: ../../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync, camera: image_02, frames: "40:50"}
  - {type: kitti_raw, path: ../../shared/data/kitti_raw_0928, camera: image_00}
steps: 2400
batch_size: 4
lr: 0.0002
init_from: ../runs/cascade/stage2/best.pt
train_iters: 4
model: {iters: 4}
val_every: 300
val_samples: 8
checkpoint_every: 100
num_workers: 1
threads: 1
