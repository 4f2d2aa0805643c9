# @package _global_
# One change against the 2-ON baseline (preset=learn_2on from scratch, NoMap + the three auxiliary
# losses, 1.5M env steps, seeds 0 and 1): a cost of 1.0 for a wrong FOUND called on the action
# straight after a correct one (task.wrong_found_window=1), the failure the FOUND log shows at the
# baseline's start (a trained agent calls FOUND again at the goal it has just found). Every other
# wrong FOUND still ends the episode at no cost, as in the reference. 200 VAL episodes, argmax.
# Each finished job writes its record (and its fp16 weights) to docs/results/learn_2on_refound.
#   multion train -m ablation=learn_2on_refound hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table docs/results/learn_2on_refound
sweep_name: learn_2on_refound
threads: 1
renderer:
  num_threads: 1
record_dir: docs/results/learn_2on_refound
record_weights: true
task:
  wrong_found_penalty: 1.0
  wrong_found_window: 1
hydra:
  sweeper:
    params:
      seed: 0,1
      preset: learn_2on
      agent: no_map
      total_steps: 1500000
