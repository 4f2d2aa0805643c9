# @package _global_
# Table 2 of the paper at its scale: the four agents x {no aux, three aux losses} x 3 seeds.
#   multion train -m ablation=agents_paper device=auto
sweep_name: agents_paper
compare_random: false  # one random-agent evaluation per job would be wasted time
hydra:
  sweeper:
    params:
      preset: paper
      num_envs: 16
      total_steps: 70000000
      checkpoint_every: 500
      eval_episodes: 1000
      agent: no_map,proj_neural_map,oracle_map,oracle_ego_map
      loss/aux: "[],[direction,distance,observed]"
      seed: 1,2,3
