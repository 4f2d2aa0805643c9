# @package _global_
# The fp32 arm of the precision check on the learning preset: NoMap with the three auxiliary losses
# on preset=learn_1on, 640k env steps, precision=fp32 (the bf16 arm on a CPU with AMX / AVX512-BF16 is
# ablation=learn_1on_batch's 4-minibatch jobs, precision=auto), seeds 0 and 1, one thread per job;
# 200 val episodes with argmax actions.
#   multion train -m ablation=learn_1on_fp32 hydra/launcher=joblib hydra.launcher.n_jobs=2
sweep_name: learn_1on_fp32
threads: 1
precision: fp32
renderer:
  num_threads: 1
hydra:
  sweeper:
    params:
      seed: 0,1
      preset: learn_1on
      agent: no_map
      total_steps: 640000
