# OracleEgoMap sized for the small presets' houses, as oracle_map_small: f_m reads the centred 25
# cells of the task's 50-cell seen-objects crop; the task and its labels stay the reference's.
#   multion train preset=learn_2on agent=oracle_ego_map_small
defaults:
  - oracle_ego_map
  - _self_

input_crop: 25
