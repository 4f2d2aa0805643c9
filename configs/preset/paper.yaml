# @package _global_
# The paper's benchmark sizes (Marza et al. 2022 / the Multi-ON challenge on Matterport3D):
# 61 / 11 / 18 train / val / test scenes, 1,000 evaluation episodes of 3-ON, 2,500-step limit,
# 256x256 RGB-D with a 79 deg HFOV. Heavy on a CPU: use it on a cluster.
scene:
  min_rooms: 4  # the procedural defaults: 4-7 rooms of 40-150 m^2 (train.yaml's are smaller)
  max_rooms: 7
  min_area: 40.0
  max_area: 150.0
  num_train_scenes: 61
  num_val_scenes: 11
  num_test_scenes: 18
dataset:
  num_episodes: 1000
  num_goals: 3
  max_distance: 20.0  # the challenge's 2-20 m legs
task:
  max_steps: 2500
renderer:
  width: 256
  height: 256
  hfov: 79.0
oracle:
  object_cells: 3  # reference: each goal marks a 3x3 block of 0.8 m cells (habitat/core/env.py l. 295-304)
  direction_bins_centered: true  # reference: ((deg - 15) mod 360) // 30, bins centred on ahead (aux_losses_utils.py l. 66)
