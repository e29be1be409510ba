# Stage 3 (+-0.5 deg / +-0.05 m / +-1 % intrinsics) with the fixed edge channels (model.edge_channels),
# starting from the shipped stage3.pt (the new input channels start at zero weight). Data paths are
# relative to this file; the simulated drives are those of configs/stage2_edges.yaml (seeds 201-208,
# made by the commands listed there; 208 is held out).
#   OMP_NUM_THREADS=1 camlidar train configs/stage3_edges.yaml --out runs/cascade/stage3e
name: stage3
stage: 3
seed: 333
perturbation: {rotation_deg: 0.5, translation_m: 0.05, intrinsics_frac: 0.01}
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
steps: 4000
batch_size: 4
lr: 0.0003
match_weight: 1.0
init_from: ../src/camlidar/weights/stage3.pt
train_iters: 4
model: {iters: 4, edge_channels: true}
val_every: 250
val_samples: 16
checkpoint_every: 250
num_workers: 1
threads: 1
