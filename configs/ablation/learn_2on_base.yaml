# @package _global_
# The 2-ON baseline at a budget where it learns: preset=learn_2on from scratch, NoMap + the three
# auxiliary losses, the main job's recipe, 1.5M env steps (5x the 300k of ablation=table2_small),
# seeds 0 and 1, one thread per job, two at a time; 200 VAL episodes with argmax actions. Each
# finished job writes its record (and its fp16 weights) to docs/results/learn_2on_base.
#   multion train -m ablation=learn_2on_base hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table docs/results/learn_2on_base
sweep_name: learn_2on_base
threads: 1
renderer:
  num_threads: 1
record_dir: docs/results/learn_2on_base
record_weights: true
hydra:
  sweeper:
    params:
      seed: 0,1
      preset: learn_2on
      agent: no_map
      total_steps: 1500000
