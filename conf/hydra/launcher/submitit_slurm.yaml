# SLURM clusters through submitit (pip install "torchrl-atq[cluster]"):
#   python sota_scripts/atq_sac_online.py -m hydra/launcher=submitit_slurm hydra.launcher.partition=gpu \
#       experiment=fig2
# One GPU and a few CPU cores per job; the paper's runs took about 5 h on an RTX 3090 each.
defaults:
  - submitit_slurm
timeout_min: 720
cpus_per_task: 4
gpus_per_node: 1
tasks_per_node: 1
mem_gb: 32
nodes: 1
partition: null
array_parallelism: 64
