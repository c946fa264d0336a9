# SLURM clusters through Hydra's submitit launcher (pip install "torchrl-atq[cluster]"), with the settings
# that let a job survive its time limit and preemption (docs/online.md, "Run on a cluster"):
#   python sota_scripts/atq_sac_online.py -m hydra/launcher=slurm hydra.launcher.partition=gpu \
#       experiment=fig2 hydra.sweep.dir=runs/fig2
# (hydra/launcher=submitit_slurm is the plugin's own config: no requeue, 60 min.) One GPU and a few CPU
# cores per job; the paper's runs took about 5 h on an RTX 3090 each.
# signal_delay_s: SLURM sends SIGUSR2 this long before the time limit; the run checkpoints at its next
# update (a 1M-transition replay buffer is 0.1-2.7 GB to write: benchmarks/checkpoint_cost.py) and submitit requeues the job.
# max_num_timeout: how many times a job hitting its time limit is requeued (preemptions do not count).
defaults:
  - submitit_slurm
timeout_min: 720
signal_delay_s: 300
max_num_timeout: 3
cpus_per_task: 4
gpus_per_node: 1
tasks_per_node: 1
mem_gb: 32
nodes: 1
partition: null
array_parallelism: 64
