# @package _global_
# The training side of preset=learn_3on_large: preset=learn_3on's chain (2-ON for 1.5M env steps,
# then 3-ON for 1M), with the first stage's step limit that of preset=learn_2on_large (600).
defaults:
  - learn_3on
  - _self_

stages:
  - {name: 2on, total_steps: 1500000, dataset: {num_goals: 2}, task: {max_steps: 600}}
  - {name: 3on, total_steps: 1000000}
