# @package _global_
# The small-budget recipe with two seeds (docs/results.md): NoMap with the three auxiliary losses
# on learn_1on, 300k env steps, train.yaml's recipe (constant lr and clip, max grad norm 0.5, the
# auxiliary gradients clipped apart) against the reference's (lr and clip decayed to 0 over the
# run, max grad norm 0.2, one joint clip: configs/recipe_change/reference.yaml), seeds 0 and 1
# varying slowest = 4 jobs. Trained on train, evaluated on 200 val episodes (argmax); the test
# split stays the reproduction's.
#   multion train -m ablation=recipe_1on_c hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table recipe_1on_c contrast=recipe_change
sweep_name: recipe_1on_c
compare_random: false
threads: 1
renderer:
  num_threads: 1
hydra:
  sweeper:
    params:
      seed: 0,1
      +recipe_change: reference,none
      agent: no_map
      preset: learn_1on
      total_steps: 300000
