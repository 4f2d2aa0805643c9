# @package _global_
# The oracle agents on the 3-ON chain, SECOND STAGE (the first: ablation=oracle_2on): 3-ON
# (preset=learn_3on's task) for 1M env steps, each job from its own first-stage record's weights
# (init_from=record:docs/results/oracle_2on) with a fresh optimizer, step count and schedule, as
# table2_3on's jobs. 8 jobs; 200 TEST episodes with argmax actions, the same episodes as Table 2
# small's (dataset seed 0 of the test split); records and fp16 weights in docs/results/oracle_3on.
# About 7 h (OracleMap) and 4-5 h (OracleEgoMap) per job on the AMD EPYC in fp32.
#   multion train -m ablation=oracle_3on hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table docs/results/oracle_3on:docs/results/table2_3on paper=agents
sweep_name: oracle_3on
threads: 1
renderer:
  num_threads: 1
record_dir: docs/results/oracle_3on
record_weights: true
init_from: record:docs/results/oracle_2on
stages: []  # one stage: the chain's second (its first is the other grid)
eval_split: test
eval_episodes: 200
hydra:
  sweeper:
    params:
      seed: 0,1
      preset: learn_3on
      total_steps: 1000000
      agent: oracle_map,oracle_ego_map
      loss/aux: "[direction,distance,observed],[]"
