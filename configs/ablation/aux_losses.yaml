# @package _global_
# Table 1 of the paper, small version (about 80 minutes on 2 CPU cores with 2 parallel jobs):
# ProjNeuralMap with the six auxiliary-loss combinations of the paper x 3 seeds = 18 jobs,
# on the learn_1on preset (1-ON, small houses) for 60k env steps per job.
#   multion train -m ablation=aux_losses hydra/launcher=joblib hydra.launcher.n_jobs=2
# Sized for the small houses, not for the table: a 32-cell map (25.6 m) and a 25-cell crop
# (20 m) cover a learn_1on house (at most 50 m^2, goals at most 6 m away) and halve the cost
# of a step against the 64/51 defaults. A young policy mostly loops under argmax, so the
# final evaluation samples its actions (eval_deterministic=false); the paper-scale version
# (ablation=aux_losses_paper) keeps the paper's argmax protocol.
sweep_name: aux_losses
compare_random: false  # one random-agent evaluation per job would be wasted time
threads: 1             # one core per job: run two jobs side by side on a 2-core machine
renderer:
  num_threads: 1
eval_deterministic: false
hydra:
  sweeper:
    params:
      agent: proj_neural_map
      preset: learn_1on
      total_steps: 60000
      agent.map_size: 32
      agent.crop_size: 25
      loss/aux: "[],[observed],[distance],[direction],[direction,distance],[direction,distance,observed]"
      seed: 1,2,3
