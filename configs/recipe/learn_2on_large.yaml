# @package _global_
# The training side of preset=learn_2on_large: preset=learn_2on's recipe and budget (2M env steps,
# 16 envs x 128 steps, 200 evaluation episodes), unchanged; a grid sets its own total_steps.
defaults:
  - learn_2on
  - _self_
