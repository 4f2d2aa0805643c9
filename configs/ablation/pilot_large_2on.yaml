# @package _global_
# A PILOT, not a table (issue 43): can the agents learn 2-ON at CPU scale in the larger houses of
# preset=learn_2on_large, where the scripted explorers say a memory of the whole episode has room,
# and does the map agent gain there on NoMap? NoMap and ProjNeuralMap-fine (its map sized for these
# houses, arm/proj_neural_map_fine_large.yaml), both with the three auxiliary losses, seed 1 (a
# selection seed; the tables' seeds are 3 and up), 1M env steps (the map agent trains at about 190
# env-steps/s in these houses: 1.5M would not fit a working stretch), fp32, one thread a job, the
# two jobs side by side; 200 VAL episodes (argmax).
#   multion train -m ablation=pilot_large_2on hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table docs/results/pilot_large_2on legs=true ends=true 'contrast=[arm]'
# The protocol (fixed 2026-12-25 before its jobs ran): docs/results.md, "A pilot in larger houses".
sweep_name: pilot_large_2on
threads: 1
precision: fp32
renderer:
  num_threads: 1
record_dir: docs/results/pilot_large_2on
record_weights: true
eval_split: val
eval_episodes: 200
hydra:
  sweeper:
    params:
      seed: 1
      preset: learn_2on_large
      total_steps: 1000000
      +arm: proj_neural_map_fine_large,no_map
      loss/aux: "[direction,distance,observed]"
