# @package _global_
# Issue 43's selection of a map agent whose map is not starved, STAGE A (its protocol, fixed on
# 2026-12-24 before any of its jobs ran: docs/results.md, "Follow-up: choosing the map agent"):
# ProjNeuralMap-small's two variants, agent=proj_neural_map_fit (f_m's strides fit the 25-cell crop:
# 32 x 4 x 4 reach the linear layer) and agent=proj_neural_map_fine (the same f_m, projecting f_o's
# first conv, 15 x 15, in place of its 4 x 4 last) x seeds 1, 2 = 4 jobs, with the three auxiliary
# losses, on table2_2on's first stage: 2-ON from scratch, preset=learn_2on, 1.5M env steps, the
# main job's recipe (ppo.lr 2.5e-4), 200 VAL episodes (argmax). Seeds 1 and 2 because table2_2on's
# ProjNeuralMap-small + aux records of those seeds trained on the same machine kind (a 2-core AMD
# EPYC without bf16 instructions) in the same precision: the baseline the variants are read
# against. Precision pinned to fp32 for every job of the grid, whatever the machine. The seed
# varies slowest: two jobs side by side (one thread each) are one seed's two variants.
#   multion train -m ablation=select_pnm_2on hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table docs/results/select_pnm_2on
sweep_name: select_pnm_2on
threads: 1
precision: fp32
renderer:
  num_threads: 1
record_dir: docs/results/select_pnm_2on
record_weights: true
eval_split: val
eval_episodes: 200
hydra:
  sweeper:
    params:
      seed: 1,2
      preset: learn_2on
      total_steps: 1500000
      agent: proj_neural_map_fit,proj_neural_map_fine
      loss/aux: "[direction,distance,observed]"
