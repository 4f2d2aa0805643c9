# @package _global_
# An arm: an agent with its own recipe, swept as one factor (+arm=proj_neural_map_fine,no_map).
# ProjNeuralMap-fine (agent/proj_neural_map_fine.yaml) at the learning rate issue 43's selection
# chose for it on val, 5e-4 (38.2 +/- 3.9 mean 2-ON val Success over seeds 1, 2 against 34.8 at the
# main job's 2.5e-4 and 18.8 at 1.25e-4: docs/results.md, "Follow-up: choosing the map agent",
# stage B), the rest of the recipe the main job's. A command-line ppo.lr= still wins.
defaults:
  - override /agent: proj_neural_map_fine
  - _self_

ppo:
  lr: 5.0e-4
