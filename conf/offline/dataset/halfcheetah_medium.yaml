# D4RL halfcheetah-medium-v2 (downloaded through TorchRL's D4RLExperienceReplay: needs a network).
# For a local copy: dataset.source=hdf5 dataset.path=/path/halfcheetah_medium-v2.hdf5
# Paper Table 3: beta=0.0000667, M=8. CORL SAC-N: 10 critics.
name: halfcheetah-medium
source: d4rl            # hdf5 | minari | d4rl
dataset_id: halfcheetah-medium-v2
path: null              # for source=hdf5
root: null              # d4rl cache / Minari store; null: the library's default
download: false         # minari only: fetch a missing dataset (needs a network)
env_name: HalfCheetah-v5
fraction: 1.0           # keep this fraction of the episodes (Table 1: 0.1, 0.3, 0.5)
fraction_seed: null     # null: the run's seed
terminate_on_end: false # hdf5: keep rows ending in a timeout (d4rl.qlearning_dataset's argument)
ref_min_score: null     # null: from the dataset's metadata, else D4RL's reference returns
ref_max_score: null
beta: 0.0000667
max_level: 8
num_qvalue_nets: 10
