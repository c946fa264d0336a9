# A halfcheetah "medium" file made on this machine by sota_scripts/make_dataset.py (see
# README.md, "Train offline"); its metadata carries D4RL's reference returns. Paper settings otherwise.
defaults:
  - halfcheetah_medium
  - _self_
name: local-halfcheetah-medium
source: hdf5
dataset_id: null
path: data/halfcheetah-medium-local.hdf5
