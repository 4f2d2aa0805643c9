# @package _global_
# The reference's recipe on a small budget (Marza et al. 2022's ppo_multinav.yaml, as
# preset=paper sets it, with its lr / clip decay over this run instead of 614M steps): what
# train.yaml's small-budget recipe changed. A sweep adds it with +recipe_change=reference.
ppo:
  linear_decay: true  # lr and clip decay linearly to 0 at the end of the run (decay_steps: total_steps)
  max_grad_norm: 0.2
loss:
  aux_grad_mode: joint  # one clip of the summed PPO + auxiliary gradient
