# @package _global_
# A second PILOT in the larger houses (issue 43): the second edition's first-stage agents
# (ablation=table2b_2on: 2-ON in the small houses, 1.5M env steps) continued for 500k env steps
# in preset=learn_2on_large's houses, from their records' weights (a fresh optimizer, step count
# and schedule): does a curriculum reach, in a working stretch, what training from scratch there
# did not (ablation=pilot_large_2on: 1.0 and 2.0 % at 1M)? The arms and recipes are table2b_2on's
# unchanged (the map agent keeps its 32-cell map: the crop and weights do not depend on it; it
# leaves a far corner out of the largest houses), fp32, one thread a job; 200 VAL episodes (argmax).
# Run so far: seed 3 with the three losses, its two arms side by side:
#   multion train -m ablation=pilot_large_2on_from_small hydra/launcher=joblib hydra.launcher.n_jobs=2 seed=3 'loss/aux=[direction,distance,observed]'
#   multion table docs/results/pilot_large_2on_from_small legs=true ends=true 'contrast=[arm]'
# The protocol (fixed 2026-12-25 before its jobs ran): docs/results.md, "A pilot in larger houses".
sweep_name: pilot_large_2on_from_small
threads: 1
precision: fp32
renderer:
  num_threads: 1
record_dir: docs/results/pilot_large_2on_from_small
record_weights: true
init_from: record:docs/results/table2b_2on
eval_split: val
eval_episodes: 200
hydra:
  sweeper:
    params:
      seed: 3,4
      preset: learn_2on_large
      total_steps: 500000
      +arm: proj_neural_map_fine,no_map
      loss/aux: "[direction,distance,observed],[]"
