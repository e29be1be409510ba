# Stage 2 (+-2 deg / +-0.2 m / +-3 % intrinsics) with the fixed edge channels (model.edge_channels),
# starting from the shipped stage2.pt (the new input channels start at zero weight). Data paths are
# relative to this file. Simulated drives, made first with (seeds 201-208; 208 is held out):
#   camlidar simulate runs/sim/s201 --frames 20 --seed 201 --trajectory turns --moving 2
#   camlidar simulate runs/sim/s202 --frames 20 --seed 202 --trajectory scurve --camera wide --lidar vlp32
#   camlidar simulate runs/sim/s203 --frames 20 --seed 203 --trajectory random --lidar os128 --moving 3
#   camlidar simulate runs/sim/s204 --frames 20 --seed 204 --trajectory stop-and-go --camera pinhole
#   camlidar simulate runs/sim/s205 --frames 20 --seed 205 --trajectory turns --camera wide --moving 1
#   camlidar simulate runs/sim/s206 --frames 20 --seed 206 --trajectory scurve --lidar os128
#   camlidar simulate runs/sim/s207 --frames 20 --seed 207 --trajectory random --camera pinhole --lidar vlp32 --moving 2
#   camlidar simulate runs/sim/s208 --frames 20 --seed 208 --trajectory turns
# then: OMP_NUM_THREADS=1 camlidar train configs/stage2_edges.yaml --out runs/cascade/stage2e
name: stage2
stage: 2
seed: 222
perturbation: {rotation_deg: 2.0, translation_m: 0.2, intrinsics_frac: 0.03}
augment: {remap_prob: 0.5, max_radial: 0.25, mirror_prob: 0.5, color_jitter: 0.2, gray_prob: 0.15, crop: [384, 192]}
train_sources:
  - {type: kitti_raw, path: ../../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync, camera: image_02, frames: "0:40"}
  - {type: folder, path: ../runs/sim/s201}
  - {type: folder, path: ../runs/sim/s202}
  - {type: folder, path: ../runs/sim/s203}
  - {type: folder, path: ../runs/sim/s204}
  - {type: folder, path: ../runs/sim/s205}
  - {type: folder, path: ../runs/sim/s206}
  - {type: folder, path: ../runs/sim/s207}
val_sources:
  - {type: kitti_raw, path: ../../shared/data/kitti_raw/2011_09_26/2011_09_26_drive_0000_sync, camera: image_02, frames: "40:50"}
  - {type: kitti_raw, path: ../../shared/data/kitti_raw_0928, camera: image_00}
  - {type: folder, path: ../runs/sim/s208, frames: "0:10"}
steps: 5000
batch_size: 4
lr: 0.0003
match_weight: 1.0
init_from: ../src/camlidar/weights/stage2.pt
train_iters: 4
model: {iters: 4, edge_channels: true}
val_every: 250
val_samples: 16
checkpoint_every: 250
num_workers: 1
threads: 1
