# proj_neural_map_fine whose f_m reads the map crop gated by the current target, channel by channel
# (crop * 2 sigmoid(g[target]), g zero at the start). The map keeps the goals already found; on
# seed 3 of the second edition, clearing it before each write cut the map agent's FOUND in front of
# a goal already found from 19 to 7 of 200 test episodes (docs/results.md): the gate lets f_m weigh
# the goal sought over the ones found.
#   multion train preset=learn_2on agent=proj_neural_map_gated
defaults:
  - proj_neural_map_fine
  - _self_

target_gate: true
