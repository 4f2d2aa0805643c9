# @package _global_
# Table 2 small, SECOND EDITION (issue 43), FIRST STAGE: the 3-ON chain of table2_2on / table2_3on
# with ProjNeuralMap-small replaced by the map agent issue 43's selection chose on val,
# ProjNeuralMap-fine at ppo.lr 5e-4 (configs/arm/proj_neural_map_fine.yaml), beside NoMap at the
# main job's recipe (configs/arm/no_map.yaml). 2-ON from scratch (preset=learn_2on, 1.5M env
# steps), each arm without and with the three auxiliary losses, x fresh seeds 3-5 = 12 jobs, fp32
# pinned, one thread a job; 200 VAL episodes (argmax); records and fp16 weights in
# docs/results/table2b_2on, which the second stage (ablation=table2b_3on) starts from. Each job is
# table2_2on's job of the same agent, loss set and seed but for the agent, M's ppo.lr, the seed,
# the precision and the folders (tests/experiments/test_sweep.py checks it, config for config).
# The seed varies slowest, the arm next: two jobs side by side are one agent's two loss sets. A
# seed is a block: its jobs (both stages) run on one machine kind; run one seed at a time.
# One arm of one seed a working stretch (its two loss sets side by side, about 2 h a stretch):
#   multion train -m ablation=table2b_2on hydra/launcher=joblib hydra.launcher.n_jobs=2 seed=3 +arm=proj_neural_map_fine
#   multion table docs/results/table2b_2on legs=true 'contrast=[loss/aux,arm]'
# The protocol (fixed 2026-12-24 before any job ran): docs/results.md, "Table 2 small, second edition".
sweep_name: table2b_2on
threads: 1
precision: fp32
renderer:
  num_threads: 1
record_dir: docs/results/table2b_2on
record_weights: true
eval_split: val
eval_episodes: 200
hydra:
  sweeper:
    params:
      seed: 3,4,5
      preset: learn_2on
      total_steps: 1500000
      +arm: proj_neural_map_fine,no_map
      loss/aux: "[direction,distance,observed],[]"
