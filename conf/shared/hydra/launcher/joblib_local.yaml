# Local parallel runs through joblib (pip install "torchrl-atq[cluster]"):
#   python sota_scripts/atq_sac_online.py -m hydra/launcher=joblib_local seed=0,1,2 estimator=atq,sac
# Each job is a separate process; keep n_jobs * num_threads <= the machine's cores.
defaults:
  - joblib
n_jobs: 2
backend: loky
prefer: processes
