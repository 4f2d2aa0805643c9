# @package _global_
# The oracle agents on the 3-ON chain (follow-up 1 of Table 2 small: the paper's upper bounds; its
# protocol, fixed on 2026-12-21 before any of its jobs ran: docs/results.md, "The follow-ups"),
# FIRST STAGE: OracleMap and OracleEgoMap x {no aux, all three} x seeds 0, 1 = 8 jobs, 2-ON from
# scratch for 1.5M env steps, each evaluated on 200 VAL episodes, records and fp16 weights in
# docs/results/oracle_2on: table2_2on's jobs with the agent changed (the same task, budget, recipe and
# auxiliary labels; the oracle crop is the reference's 50 cells, oracle.crop_size, which also sets the
# distance label's classes, so it stays). The slow grid: OracleMap's update embeds a 50 x 50 x 2
# crop; benchmarks/train_throughput.py measures both oracle agents at 122-124 env-steps/s end to end at
# one thread (docs/results/benchmark_oracle_small_2026-12-24.txt), about 3.4 h per job alone on a
# 2-core AMD EPYC in fp32, more than a working stretch (the rows that fit one: oracle_small_2on).
#   multion train -m ablation=oracle_2on hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table docs/results/oracle_2on
sweep_name: oracle_2on
threads: 1
renderer:
  num_threads: 1
record_dir: docs/results/oracle_2on
record_weights: true
eval_split: val
eval_episodes: 200
hydra:
  sweeper:
    params:
      seed: 0,1
      preset: learn_2on
      total_steps: 1500000
      agent: oracle_map,oracle_ego_map
      loss/aux: "[direction,distance,observed],[]"
