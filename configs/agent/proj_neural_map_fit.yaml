# ProjNeuralMap-small with an f_m whose strides fit its 25-cell crop: k4 s2, k3 s2, k2 s1 (32, 64,
# 32 channels) leave 32 x 4 x 4 = 512 numbers for the linear layer, where the reference's k6 s3,
# k4 s2, k2 s1 leave 32 x 1 x 1 of a 25-cell crop (issue 43's first variant). f_m costs 2.7 M
# multiply-adds per step against the small agent's 2.0 M.
#   multion train preset=learn_2on agent=proj_neural_map_fit
defaults:
  - proj_neural_map_small
  - _self_

map_encoder_spec: [[32, 4, 2], [64, 3, 2], [32, 2, 1]]
