# @package _global_
# The paper's benchmark sizes (Marza et al. 2022 / the Multi-ON challenge on Matterport3D):
# 61 / 11 / 18 train / val / test scenes, 1,000 evaluation episodes of 3-ON, 2,500-step limit,
# 256x256 RGB-D with a 79 deg HFOV. Heavy on a CPU: use it on a cluster.
scene:
  num_train_scenes: 61
  num_val_scenes: 11
  num_test_scenes: 18
dataset:
  num_episodes: 1000
  num_goals: 3
task:
  max_steps: 2500
renderer:
  width: 256
  height: 256
  hfov: 79.0
oracle:
  object_cells: 3  # reference: each goal marks a 3x3 block of 0.8 m cells (habitat/core/env.py l. 295-304)
  direction_bins_centered: true  # reference: ((deg - 15) mod 360) // 30, bins centred on ahead (aux_losses_utils.py l. 66)
