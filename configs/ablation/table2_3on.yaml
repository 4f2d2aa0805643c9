# @package _global_
# Table 2 small on the 3-ON chain, SECOND STAGE (the first: ablation=table2_2on): 3-ON
# (preset=learn_3on's task: three goals, a 400-step limit, the same houses) for 1M env steps, each
# job from its own first-stage record's weights (init_from=record:docs/results/table2_2on: the record
# of the same agent, loss set and seed) with a fresh optimizer, step count and schedule, as the
# chain's second stage does. 12 jobs, one thread each. The table's evaluation: 200 TEST episodes
# with argmax actions, the same episodes for every job (dataset seed 0 of the test split); records
# and fp16 weights in docs/results/table2_3on.
#   multion train -m ablation=table2_3on hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table docs/results/table2_3on paper=agents 'contrast=[loss/aux,agent]'
# The protocol (fixed 2026-12-17 before any job ran): docs/results.md, "Table 2 small".
sweep_name: table2_3on
threads: 1
renderer:
  num_threads: 1
record_dir: docs/results/table2_3on
record_weights: true
init_from: record:docs/results/table2_2on
stages: []  # one stage: the chain's second (its first is the other grid)
eval_split: test
eval_episodes: 200
hydra:
  sweeper:
    params:
      seed: 0,1,2
      preset: learn_3on
      total_steps: 1000000
      agent: proj_neural_map_small,no_map
      loss/aux: "[direction,distance,observed],[]"
