# @package _global_
# The small-budget recipe, first round (issue: learning at CPU scale): NoMap with the three
# auxiliary losses on learn_1on, 300k env steps, the lr / clip schedule (decay to 0 at the end
# of the run, or constant) x the gradient clip (the reference's 0.2, or 0.5), 2 seeds = 8 jobs.
# Trained on train, evaluated on val (200 episodes, argmax); the test split is kept for the
# reproduction's final tables.
#   multion train -m ablation=recipe_1on hydra/launcher=joblib hydra.launcher.n_jobs=2
sweep_name: recipe_1on
compare_random: false
threads: 1
renderer:
  num_threads: 1
hydra:
  sweeper:
    params:
      agent: no_map
      preset: learn_1on
      total_steps: 300000
      ppo.linear_decay: true,false
      ppo.max_grad_norm: 0.2,0.5
      seed: 0,1
