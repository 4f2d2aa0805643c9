# @package _global_
# The recurrent batch shape on the learning preset (the throughput work's learning check): NoMap with
# the three auxiliary losses on preset=learn_1on, 640k env steps, with the default precision and GRU
# (precision=auto, gru_impl=auto), 4 minibatches of 4 env sequences (the recipe's) against 2 of 8,
# 2 epochs each, seeds 0 and 1, one thread per job; 200 val episodes with argmax actions.
#   multion train -m ablation=learn_1on_batch hydra/launcher=joblib hydra.launcher.n_jobs=2
sweep_name: learn_1on_batch
threads: 1
renderer:
  num_threads: 1
hydra:
  sweeper:
    params:
      ppo.num_minibatches: 4,2
      seed: 0,1
      preset: learn_1on
      agent: no_map
      total_steps: 640000
