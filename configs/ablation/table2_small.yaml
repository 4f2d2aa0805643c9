# @package _global_
# Table 2 of the paper at a 2-core CPU's scale (the reproduction, docs/results.md): NoMap and
# ProjNeuralMap (agent=proj_neural_map_small, its map sized for these houses), each without and
# with the three auxiliary losses, x 3 seeds = 12 jobs. 2-ON (preset=learn_2on), 300k env steps
# per job, the main job's recipe; trained on the train split, evaluated on 200 TEST episodes with
# argmax actions (the same episodes for every job). One thread per job, two jobs at a time.
# The seed varies slowest, so that each finished block of four jobs is one seed of every row.
#   multion train -m ablation=table2_small hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion train -m ablation=table2_small hydra/launcher=joblib hydra.launcher.n_jobs=2 sweep_resume=latest
#   multion table table2_small paper=agents contrast=loss/aux
sweep_name: table2_small
compare_random: false
threads: 1
renderer:
  num_threads: 1
eval_split: test
eval_episodes: 200
loss:
  aux_clip_every: 1  # the clip factors measured on every minibatch (exact), as the grid was started
hydra:
  sweeper:
    params:
      seed: 0,1,2
      preset: learn_2on
      total_steps: 300000
      agent: no_map,proj_neural_map_small
      loss/aux: "[],[direction,distance,observed]"
