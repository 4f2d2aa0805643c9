# @package _global_
# Table 1 of the paper, small version (fits a laptop: the learn_1on preset, 100k steps per job):
# ProjNeuralMap with the six auxiliary-loss combinations of the paper x 3 seeds = 18 jobs.
#   multion train -m ablation=aux_losses
#   multion train -m ablation=aux_losses hydra/launcher=joblib hydra.launcher.n_jobs=2
sweep_name: aux_losses
compare_random: false  # one random-agent evaluation per job would be wasted time
hydra:
  sweeper:
    params:
      agent: proj_neural_map
      preset: learn_1on
      total_steps: 100000
      loss/aux: "[],[observed],[distance],[direction],[direction,distance],[direction,distance,observed]"
      seed: 1,2,3
