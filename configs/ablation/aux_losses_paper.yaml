# @package _global_
# Table 1 of the paper at its scale (3-ON, 256x256, 2,500-step limit, 70 M steps per job):
# ProjNeuralMap with the six auxiliary-loss combinations x 3 seeds. A cluster job.
#   multion train -m ablation=aux_losses_paper device=auto
sweep_name: aux_losses_paper
compare_random: false  # one random-agent evaluation per job would be wasted time
hydra:
  sweeper:
    params:
      agent: proj_neural_map
      preset: paper
      num_envs: 16
      total_steps: 70000000
      checkpoint_every: 500
      eval_episodes: 1000
      loss/aux: "[],[observed],[distance],[direction],[direction,distance],[direction,distance,observed]"
      seed: 1,2,3
