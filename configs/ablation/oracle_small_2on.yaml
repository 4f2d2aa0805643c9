# @package _global_
# Issue 43's oracle rows at CPU scale (their protocol, fixed on 2026-12-24 before any of their jobs
# ran: docs/results.md, "Follow-up: the oracle rows at CPU scale"): OracleMap and OracleEgoMap
# sized for these houses (agent=oracle_map_small / oracle_ego_map_small: f_m reads the centred 25
# cells of the task's 50-cell crop, which holds the whole house in these presets; the task and its
# labels stay the reference's) with the three auxiliary losses x seeds 3, 4 = 4 jobs, on Table 2
# small's first stage: 2-ON from scratch, preset=learn_2on, 1.5M env steps, the main job's recipe,
# 200 VAL episodes (argmax), fp32 pinned, one thread a job. Seeds 3 and 4 are the first two of
# Table 2 small's second edition (ablation=table2b_2on), whose NoMap + aux and map agent + aux jobs
# of those seeds are the rows these are read against, seed for seed, on the same val episodes.
# The seed varies slowest: two jobs side by side are one seed's two oracle agents.
#   multion train -m ablation=oracle_small_2on hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table docs/results/oracle_small_2on legs=true
sweep_name: oracle_small_2on
threads: 1
precision: fp32
renderer:
  num_threads: 1
record_dir: docs/results/oracle_small_2on
# no weights kept: no later stage starts from these jobs, and OracleMap-small's fp16 weights are
# 9 MB a job, over the repository's 8 MB a file
record_weights: false
eval_split: val
eval_episodes: 200
hydra:
  sweeper:
    params:
      seed: 3,4
      preset: learn_2on
      total_steps: 1500000
      agent: oracle_map_small,oracle_ego_map_small
      loss/aux: "[direction,distance,observed]"
