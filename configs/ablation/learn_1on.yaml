# @package _global_
# The learning preset's measurement (docs/results.md): NoMap with the three auxiliary losses on
# preset=learn_1on (1-ON in the main job's houses, the main job's recipe from train.yaml), 640k
# env steps (twice the main job), seeds 0 and 1 side by side with one thread each (two jobs at a
# time on a 2-core machine: the 45-minute budget is for both), then 200 val episodes with argmax
# actions next to the random agent on the same episodes.
#   multion train -m ablation=learn_1on hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion plot learn_1on metric=train/success window=5
sweep_name: learn_1on
threads: 1
renderer:
  num_threads: 1
hydra:
  sweeper:
    params:
      seed: 0,1
      preset: learn_1on
      agent: no_map
      total_steps: 640000
