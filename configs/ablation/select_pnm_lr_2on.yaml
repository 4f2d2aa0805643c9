# @package _global_
# Issue 43's selection of a map agent, STAGE B (its protocol, fixed on 2026-12-24 before stage A
# ran: docs/results.md, "Follow-up: choosing the map agent"; this file committed after stage A's
# records and before any of its own jobs): stage A's choice, agent=proj_neural_map_fine (34.8 mean
# val Success over seeds 1, 2 against proj_neural_map_fit's 22.5), at ppo.lr 1.25e-4 and 5e-4
# (stage A trained it at the main job's 2.5e-4) x seeds 1, 2 = 4 jobs, with the
# three auxiliary losses, on table2_2on's first stage: 2-ON from scratch, preset=learn_2on, 1.5M env
# steps, 200 VAL episodes (argmax), fp32 pinned, one thread a job. The rule: of the three learning
# rates (stage A's records give 2.5e-4), the highest mean val Success over seeds 1, 2; within 2
# points, the higher P(goal 1). The seed varies slowest: two jobs side by side are one seed's two
# learning rates.
#   multion train -m ablation=select_pnm_lr_2on hydra/launcher=joblib hydra.launcher.n_jobs=2
#   multion table docs/results/select_pnm_lr_2on:docs/results/select_pnm_2on legs=true
sweep_name: select_pnm_lr_2on
threads: 1
precision: fp32
renderer:
  num_threads: 1
record_dir: docs/results/select_pnm_lr_2on
record_weights: true
eval_split: val
eval_episodes: 200
hydra:
  sweeper:
    params:
      seed: 1,2
      preset: learn_2on
      total_steps: 1500000
      agent: proj_neural_map_fine
      ppo.lr: 1.25e-4,5e-4
      loss/aux: "[direction,distance,observed]"
