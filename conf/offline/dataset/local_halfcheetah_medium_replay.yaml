# A halfcheetah "medium-replay" file made on this machine by sota_scripts/make_dataset.py medium-replay:
# the replay buffer of the online study's HalfCheetah SAC seed-0 run at 35k frames (35 episodes;
# docs/results/offline_data_fraction_pilot.md has the commands). Its metadata carries the reference returns of the local
# files (random -272.447, expert 1961.518), so its scores mean what the local medium file's mean.
defaults:
  - halfcheetah_medium_replay
  - _self_
name: local-halfcheetah-medium-replay
source: hdf5
dataset_id: null
path: data/halfcheetah-medium-replay-local.hdf5
