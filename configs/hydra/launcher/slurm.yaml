# A sweep as a SLURM job array (Hydra's submitit launcher): one array task per job of the grid,
# each one multion train run (1 task, 1 GPU, 10 CPUs). Sized for one 70 M-step paper-scale job.
#   multion train -m ablation=agents_paper hydra/launcher=slurm hydra.launcher.partition=gpu device=auto
# Override any key on the command line:
#   hydra.launcher.partition=gpu          SLURM partition (null: the cluster's default partition)
#   hydra.launcher.account=myproject      hydra.launcher.qos=high      hydra.launcher.constraint=a100
#   hydra.launcher.gpus_per_node=1        hydra.launcher.cpus_per_task=10       hydra.launcher.mem_gb=32
#   hydra.launcher.timeout_min=2880       hydra.launcher.array_parallelism=8 (array tasks running at once)
#   'hydra.launcher.setup=[module load cuda]'  (shell lines run in the sbatch script before srun)
#   '+hydra.launcher.additional_parameters={mail-type:END,mail-user:me@lab.org}'  (other sbatch options)
# The sweep directory (hydra.sweep.dir, default multirun/<date>_<time>) must be on a file system
# that the login node and the compute nodes share: it holds sweep.json, jobs/, each job's
# checkpoints and submitit's logs and pickles (submitit_folder). The jobs run the python that
# submitted them (sys.executable), so the environment must be visible on the nodes too.
# Keys the plugin accepts: hydra_plugins/hydra_submitit_launcher/config.py (SlurmQueueConf).
defaults:
  - submitit_slurm

partition: null          # null: the cluster's default partition
nodes: 1
tasks_per_node: 1        # one process per job (training is single-process)
gpus_per_node: 1
cpus_per_task: 10        # the renderer ray-casts on the CPU: pair with threads= / renderer.num_threads=
mem_gb: 32
# A 70 M-step paper-scale job (256x256, 16 envs) at an estimated ~300-500 env steps/s is about
# 40-65 h; 72 h is a common partition limit. A small ablation (ablation=agents) needs far less.
timeout_min: 4320
array_parallelism: 8     # at most 8 array tasks at once (the 24-job agents_paper grid in 3 waves)
# Time limits and preemption: SLURM sends SIGUSR2 signal_delay_s before timeout_min (and at a
# preemption where the cluster sets SlurmctldParameters=preempt_send_user_signal); the job finishes
# its update, writes a checkpoint and is requeued (scontrol requeue), and the requeued job continues
# from its latest.pt in the same mlflow run. A job is requeued after at most max_num_timeout time
# limits (preemptions do not count); past them it is recorded STOPPED and the sweep continues with
#   multion train -m <the same overrides> sweep_resume=<sweep dir>
# signal_delay_s must cover the update in progress and its checkpoint (120 s is ample for
# paper-scale updates of a few seconds); a signal during the final evaluation requeues at once.
max_num_timeout: 3
signal_delay_s: 120
name: multion_${hydra.job.config_name}
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
