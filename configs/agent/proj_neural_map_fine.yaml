# proj_neural_map_fit projecting f_o's first conv (post-ReLU, 32 x 15 x 15 at 64 x 64, upsampled to
# the 16 x 16 projection grid) in place of its last (4 x 4 at 64 x 64, the reference's layer): a
# finer picture of what is where in the map (issue 43's second variant).
#   multion train preset=learn_2on agent=proj_neural_map_fine
defaults:
  - proj_neural_map_fit
  - _self_

projection_layer: 1
