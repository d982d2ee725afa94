# brl run classical [preset=NAME] [key=value ...]
defaults:
  - preset: classical
  - _self_
runs: null               # override every experiment's number of runs (null: the preset's)
experiments: null        # names of the preset's experiments to run (null: all of them)
seed: 0
device: cpu
progress: true           # tqdm progress bar
plot: true               # <preset>.png with the reward / regret curves
output_dir: runs/classical
logger:
  backend: wandb         # wandb | csv | tensorboard | none
  mode: offline
  project: brl-torchrl
  dir: runs
