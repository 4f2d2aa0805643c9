# @package _global_
# Table 2 of the paper, small version: the four agents, each without and with the three
# auxiliary losses, x 3 seeds = 24 jobs (the learn_1on preset, 100k steps per job).
#   multion train -m ablation=agents
sweep_name: agents
compare_random: false  # one random-agent evaluation per job would be wasted time
hydra:
  sweeper:
    params:
      preset: learn_1on
      total_steps: 100000
      agent: no_map,proj_neural_map,oracle_map,oracle_ego_map
      loss/aux: "[],[direction,distance,observed]"
      seed: 1,2,3
