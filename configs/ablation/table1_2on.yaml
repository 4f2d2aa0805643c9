# @package _global_
# Table 1 small on the 3-ON chain (follow-up 2 of Table 2 small; its protocol, fixed on 2026-12-21
# before any of its jobs ran: docs/results.md, "The follow-ups"), FIRST STAGE: ProjNeuralMap
# (agent=proj_neural_map_small) x the paper's six auxiliary-loss sets x seeds 0, 1 = 12 jobs, 2-ON
# from scratch for 1.5M env steps, each evaluated on 200 VAL episodes, records and fp16 weights in
# docs/results/table1_2on: table2_2on's jobs with more loss sets and two seeds. `agent` is a factor
# (choice of one) so that the jobs are named as table2_2on's: its ProjNeuralMap jobs without and with
# all three losses, seeds 0 and 1, ARE this grid's (the same composed config but for the grid's name
# and record folder; tests/experiments/test_sweep.py checks it). Copy those four records in first and
# the grid runs the other eight (about 2.5-3 h each on a 2-core AMD EPYC in fp32, one thread a job):
#   python -c "from multion.experiments.records import copy_record as c; [c(f'docs/results/table2_2on/proj_neural_map_small-{a}-s{s}.json', 'docs/results/table1_2on', 'table2_2on runs this job: the same composed config but for the grid name and record folder (tests/experiments/test_sweep.py)') for a in ('noaux', 'direction+distance+observed') for s in (0, 1)]"
#   multion train -m ablation=table1_2on hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table docs/results/table1_2on
sweep_name: table1_2on
threads: 1
renderer:
  num_threads: 1
record_dir: docs/results/table1_2on
record_weights: true
eval_split: val
eval_episodes: 200
hydra:
  sweeper:
    params:
      seed: 0,1
      preset: learn_2on
      total_steps: 1500000
      agent: choice(proj_neural_map_small)
      loss/aux: "[],[observed],[direction],[distance],[direction,distance],[direction,distance,observed]"
