# @package _global_
# Table 2 small on the 3-ON chain (preset=learn_3on: 2-ON 1.5M env steps, then 3-ON 1M), cut at its
# stage boundary into two grids so that each job fits one working stretch. This is the FIRST STAGE:
# 2-ON from scratch (preset=learn_2on at 1.5M env steps: the chain's first stage), NoMap and
# ProjNeuralMap (agent=proj_neural_map_small, its map sized for these houses), each without and with
# the three auxiliary losses, x seeds 0-2 = 12 jobs, the main job's recipe, one thread per job.
# Each job evaluates on 200 VAL episodes (argmax) and writes its record and fp16 weights to
# docs/results/table2_2on; the second stage (ablation=table2_3on) starts each job from its own
# record's weights. The seed varies slowest; ProjNeuralMap + aux first.
# Its NoMap + aux jobs of seeds 0 and 1 are the composed configs of ablation=learn_2on_base's
# (tests/experiments/test_sweep.py checks it), so their records are those jobs' own.
#   multion train -m ablation=table2_2on hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table docs/results/table2_2on
# The protocol (fixed 2026-12-17 before any job ran): docs/results.md, "Table 2 small".
sweep_name: table2_2on
threads: 1
renderer:
  num_threads: 1
record_dir: docs/results/table2_2on
record_weights: true
eval_split: val
eval_episodes: 200
hydra:
  sweeper:
    params:
      seed: 0,1,2
      preset: learn_2on
      total_steps: 1500000
      agent: proj_neural_map_small,no_map
      loss/aux: "[direction,distance,observed],[]"
