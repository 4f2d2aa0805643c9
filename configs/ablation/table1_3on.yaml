# @package _global_
# Table 1 small on the 3-ON chain, SECOND STAGE (the first: ablation=table1_2on): 3-ON
# (preset=learn_3on's task) for 1M env steps, each job from its own first-stage record's weights
# (init_from=record:docs/results/table1_2on) with a fresh optimizer, step count and schedule, as
# table2_3on's jobs. 12 jobs; the table: 200 TEST episodes with argmax actions, the same episodes
# for every job (dataset seed 0 of the test split); records and fp16 weights in
# docs/results/table1_3on. Its ProjNeuralMap jobs without and with all three losses, seeds 0 and 1,
# are table2_3on's (the same composed config, and their first-stage weights the same files, copied):
# copy those four records in first, as for the first stage, and the grid runs the other eight (about
# 1.7-2 h each on the AMD EPYC):
#   python -c "from multion.experiments.records import copy_record as c; [c(f'docs/results/table2_3on/proj_neural_map_small-{a}-s{s}.json', 'docs/results/table1_3on', 'table2_3on runs this job: the same composed config but for the grid name, record folder and the folder of its first-stage record (tests/experiments/test_sweep.py)') for a in ('noaux', 'direction+distance+observed') for s in (0, 1)]"
#   multion train -m ablation=table1_3on hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table docs/results/table1_3on paper=aux_losses contrast=loss/aux
sweep_name: table1_3on
threads: 1
renderer:
  num_threads: 1
record_dir: docs/results/table1_3on
record_weights: true
init_from: record:docs/results/table1_2on
stages: []  # one stage: the chain's second (its first is the other grid)
eval_split: test
eval_episodes: 200
hydra:
  sweeper:
    params:
      seed: 0,1
      preset: learn_3on
      total_steps: 1000000
      agent: choice(proj_neural_map_small)
      loss/aux: "[],[observed],[direction],[distance],[direction,distance],[direction,distance,observed]"
