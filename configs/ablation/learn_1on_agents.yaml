# @package _global_
# Both learned agents on the learning preset (docs/results.md): ProjNeuralMap
# (agent=proj_neural_map_small, its map sized for these houses) and NoMap, each with the three
# auxiliary losses, on preset=learn_1on (1-ON in the main job's houses, the main job's recipe),
# 640k env steps, seeds 0 and 1, one thread per job, two jobs at a time; each job ends with 200
# val episodes (argmax) next to the random agent on the same episodes. The agent varies slowest
# and ProjNeuralMap (about 3x slower per step) comes first, so that its two seeds run side by
# side and the two fast NoMap jobs follow. The NoMap jobs are ablation=learn_1on's again (the
# same seeds: a rerun that must give the same table).
#   multion train -m ablation=learn_1on_agents hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion plot learn_1on_agents metric=train/success window=5
sweep_name: learn_1on_agents
threads: 1
renderer:
  num_threads: 1
hydra:
  sweeper:
    params:
      agent: proj_neural_map_small,no_map
      seed: 0,1
      preset: learn_1on
      total_steps: 640000
