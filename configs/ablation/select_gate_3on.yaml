# @package _global_
# Issue 43: does the target gate remove the map agent's lapse? SECOND STAGE, the one the choice
# reads (the first: ablation=select_gate_2on). Its protocol (fixed on 2026-12-25, before any of its
# jobs ran): docs/results.md, "Follow-up: a map agent that reads its target".
# 3-ON (preset=learn_3on) for 1M env steps, each job from its own first-stage record's weights
# (init_from=record:docs/results/select_gate_2on: the record of the same arm and seed) with a fresh
# optimizer, step count and schedule: table2b_3on's ProjNeuralMap-fine + aux job but for the arm,
# the seed, the folders and the evaluation, 200 VAL episodes of the 3-ON task (argmax, dataset
# seed 0 of the val split), never the table's test episodes. 4 jobs, fp32, one thread each.
#   multion train -m ablation=select_gate_3on hydra/launcher=joblib hydra.launcher.n_jobs=2 seed=1
#   multion table docs/results/select_gate_3on legs=true ends=true 'contrast=[arm]'
sweep_name: select_gate_3on
threads: 1
precision: fp32
renderer:
  num_threads: 1
record_dir: docs/results/select_gate_3on
record_weights: true
init_from: record:docs/results/select_gate_2on
stages: []  # one stage: the chain's second (its first is the other grid)
eval_split: val
eval_episodes: 200
hydra:
  sweeper:
    params:
      seed: 1,2
      preset: learn_3on
      total_steps: 1000000
      +arm: proj_neural_map_fine,proj_neural_map_gated
      loss/aux: "[direction,distance,observed]"
