# The SLURM launcher's code path on this machine (Hydra's submitit launcher, local executor):
# every job of the grid runs as its own submitit process, pickled and unpickled as on a cluster,
# with the same sweep directory layout. Use it to try a sweep before sending it to SLURM.
#   multion train -m ablation=agents hydra/launcher=local
# Unlike SLURM, the local executor starts every job of the grid at once (it has no
# array_parallelism): keep the grid small, or use hydra/launcher=joblib hydra.launcher.n_jobs=2.
# Override on the command line:
#   hydra.launcher.timeout_min=60        a job still running then is killed
#   hydra.launcher.gpus_per_node=1       each job sees GPU 0 (0: CUDA_VISIBLE_DEVICES is empty, CPU only)
# The SLURM path of time limits and preemption runs here too: a SIGUSR2 sent to a job's process (the
# pid in <sweep dir>/<job>/checkpoints/.multion.lock; the local executor sends it itself
# signal_delay_s = 30 s before timeout_min) checkpoints the job and the executor restarts it from
# that checkpoint (up to 3 time limits; preemptions do not count).
# cpus_per_task and mem_gb are SLURM requests; the local executor does not enforce them (pin threads
# with multion's threads= and renderer.num_threads=).
# Keys the plugin accepts: hydra_plugins/hydra_submitit_launcher/config.py (LocalQueueConf).
defaults:
  - submitit_local

nodes: 1
tasks_per_node: 1
gpus_per_node: 0         # this machine has no GPU; 1 lets each job see GPU 0
cpus_per_task: 10
mem_gb: 32
timeout_min: 4320
name: multion_${hydra.job.config_name}
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
