# @package _global_
# Table 2 small, SECOND EDITION (issue 43), SECOND STAGE (the first: ablation=table2b_2on): 3-ON
# (preset=learn_3on's task: three goals, a 400-step limit, the same houses) for 1M env steps, each
# job from its own first-stage record's weights (init_from=record:docs/results/table2b_2on: the
# record of the same arm, loss set and seed) with a fresh optimizer, step count and schedule.
# 12 jobs, fp32 pinned, one thread each; each is table2_3on's job of the same agent, loss set and
# seed but for the agent, M's ppo.lr, the seed, the precision and the folders (a test checks it).
# The table's evaluation: the same 200 TEST episodes as table2_3on's, argmax (dataset seed 0 of the
# test split); records and fp16 weights in docs/results/table2b_3on. Run a seed's four first-stage
# jobs, then its four second-stage jobs, on one machine kind.
# One arm of one seed a working stretch (its two loss sets side by side, about 2 h a stretch):
#   multion train -m ablation=table2b_3on hydra/launcher=joblib hydra.launcher.n_jobs=2 seed=3 +arm=proj_neural_map_fine
#   multion table docs/results/table2b_3on paper=agents 'contrast=[loss/aux,arm]'
# The protocol (fixed 2026-12-24 before any job ran): docs/results.md, "Table 2 small, second edition".
sweep_name: table2b_3on
threads: 1
precision: fp32
renderer:
  num_threads: 1
record_dir: docs/results/table2b_3on
record_weights: true
init_from: record:docs/results/table2b_2on
stages: []  # one stage: the chain's second (its first is the other grid)
eval_split: test
eval_episodes: 200
hydra:
  sweeper:
    params:
      seed: 3,4,5
      preset: learn_3on
      total_steps: 1000000
      +arm: proj_neural_map_fine,no_map
      loss/aux: "[direction,distance,observed],[]"
