# @package _global_
# The small-budget recipe, second round: with the schedule and clip of the first probes (a
# constant lr and clip, max grad norm 0.5), NoMap without auxiliary losses against NoMap with the
# three, their gradients clipped apart from PPO's (loss.aux_grad_mode=separate), 2 seeds = 4 jobs,
# 300k env steps on learn_1on; train split, evaluated on val (200 episodes, argmax).
#   multion train -m ablation=recipe_1on_b hydra/launcher=joblib hydra.launcher.n_jobs=2
sweep_name: recipe_1on_b
compare_random: false
threads: 1
renderer:
  num_threads: 1
ppo:
  linear_decay: false
  max_grad_norm: 0.5
loss:
  aux_grad_mode: separate
hydra:
  sweeper:
    params:
      agent: no_map
      preset: learn_1on
      total_steps: 300000
      seed: 0,1
      loss/aux: "[],[direction,distance,observed]"
