# @package _global_
# One change against the 2-ON baseline (ablation=learn_2on_base: preset=learn_2on from scratch,
# NoMap + the three auxiliary losses, 1.5M env steps, seeds 0 and 1): a cost of 1.0 for a wrong
# FOUND called at another goal of the episode (task.wrong_found_at_goal_only): at the goal just
# found, or at a later goal before the current one. These are the two wrong FOUNDs the FOUND log
# shows in the baseline (at 368k steps 33 of 34 one-goal episodes ended by a FOUND at the goal just
# found, one step after it; at 983k 28 of 100 episodes ended by a FOUND at the later goal). A wrong
# FOUND near no goal still ends the episode at no cost, as in the reference. 200 VAL episodes,
# argmax. Each finished job writes its record (and its fp16 weights) to docs/results/learn_2on_goalcost.
#   multion train -m ablation=learn_2on_goalcost hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table docs/results/learn_2on_goalcost
sweep_name: learn_2on_goalcost
threads: 1
renderer:
  num_threads: 1
record_dir: docs/results/learn_2on_goalcost
record_weights: true
task:
  wrong_found_penalty: 1.0
  wrong_found_at_goal_only: true
hydra:
  sweeper:
    params:
      seed: 0,1
      preset: learn_2on
      agent: no_map
      total_steps: 1500000
