# @package _global_
# Issue 43: does the target gate remove the map agent's lapse? A selection on VAL, FIRST STAGE
# (the second: ablation=select_gate_3on). Its protocol (fixed on 2026-12-25, before any of its
# jobs ran): docs/results.md, "Follow-up: a map agent that reads its target".
# ProjNeuralMap-fine (arm/proj_neural_map_fine.yaml) against the same agent with the target gate
# (arm/proj_neural_map_gated.yaml), both at ppo.lr 5e-4, both with the three auxiliary losses,
# x seeds 1, 2 (the seeds that chose ProjNeuralMap-fine on val; no seed of the table) = 4 jobs.
# Each job is table2b_2on's ProjNeuralMap-fine + aux job but for the arm, the seed and the folders
# (a test checks it): 2-ON from scratch, preset=learn_2on, 1.5M env steps, 200 VAL episodes,
# argmax, fp32 pinned, one thread a job. The seed varies slowest: the two jobs side by side are one
# seed's two arms, on one machine.
#   multion train -m ablation=select_gate_2on hydra/launcher=joblib hydra.launcher.n_jobs=2 seed=1
#   multion table docs/results/select_gate_2on legs=true ends=true 'contrast=[arm]'
sweep_name: select_gate_2on
threads: 1
precision: fp32
renderer:
  num_threads: 1
record_dir: docs/results/select_gate_2on
record_weights: true
eval_split: val
eval_episodes: 200
hydra:
  sweeper:
    params:
      seed: 1,2
      preset: learn_2on
      total_steps: 1500000
      +arm: proj_neural_map_fine,proj_neural_map_gated
      loss/aux: "[direction,distance,observed]"
