# @package _global_
# Table 1 of the paper at a 2-core CPU's scale, with the protocol of table2_small (docs/results.md,
# "Earlier results"): ProjNeuralMap (agent=proj_neural_map_small) x the paper's six auxiliary-loss sets x
# 3 seeds = 18 jobs, 2-ON (preset=learn_2on), 300k env steps per job, the main job's recipe with
# the clip factors measured on every minibatch; trained on the train split, evaluated on 200 TEST
# episodes with argmax actions. One thread per job, two jobs at a time (about 5-6 h here).
#   multion train -m ablation=table1_small hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table table1_small paper=aux_losses contrast=loss/aux
sweep_name: table1_small
compare_random: false
threads: 1
renderer:
  num_threads: 1
eval_split: test
eval_episodes: 200
loss:
  aux_clip_every: 1
hydra:
  sweeper:
    params:
      seed: 0,1,2
      preset: learn_2on
      total_steps: 300000
      agent: proj_neural_map_small
      loss/aux: "[],[observed],[distance],[direction],[direction,distance],[direction,distance,observed]"
