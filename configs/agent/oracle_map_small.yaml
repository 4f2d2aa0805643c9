# OracleMap sized for the small presets' houses (at most ~12 x 6 m): f_m reads the centred 25 cells
# of the task's 50-cell crop (20 m, ProjNeuralMap-small's crop), the agent's cell at its centre.
# The task, its crop and the auxiliary labels stay the reference's (oracle.crop_size 50 sets the
# distance label's 36 classes); f_m's linear layer reads 32 x 8 x 8 in place of 32 x 21 x 21, and
# the agent's multiply-adds per step are 0.37x the 50-cell agent's (torch's FlopCounterMode, one
# forward + backward step).
#   multion train preset=learn_2on agent=oracle_map_small
defaults:
  - oracle_map
  - _self_

input_crop: 25
