# @package _global_
# Does the learning recipe learn 3-ON at the preset's own budget (docs/results.md)? NoMap with the
# three auxiliary losses (the learning preset's agent) on preset=learn_3on (the main job's houses,
# three goals, a 400-step limit), its recipe's 300k env steps (configs/recipe/learn_3on.yaml: the
# budget at which 2-ON learned its first goal in ablation=table2_small), seeds 0 and 1, one thread
# per job, two at a time; each job ends with 200 VAL episodes (argmax) next to the random agent on
# the same episodes (the test split stays the reproduction's).
#   multion train -m ablation=learn_3on hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table learn_3on
#   multion plot learn_3on metric=train/progress window=5
sweep_name: learn_3on
# the preset's 3-ON task alone at the budget this grid was run with (the preset's recipe is now a
# 2-ON -> 3-ON chain)
total_steps: 300000
stages: []
threads: 1
renderer:
  num_threads: 1
hydra:
  sweeper:
    params:
      seed: 0,1
      preset: learn_3on
      agent: no_map
