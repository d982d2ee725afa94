# brl run classical [preset=NAME] [key=value ...]
#   or: python recipes/classical/classical.py [-m] [key=value ...]   (Hydra: --help, --cfg job, multirun)
defaults:
  - preset: classical
  - _self_
runs: null               # override every experiment's number of runs (null: the preset's)
experiments: null        # names of the preset's experiments to run (null: all of them)
seed: 0
device: cpu
progress: true           # tqdm progress bar
plot: true               # <preset>.png with the reward / regret curves
output_dir: runs/classical  # each run writes into its own <output_dir>/<exp_name>/
logger:
  backend: wandb         # wandb | csv | tensorboard | none
  mode: offline          # wandb only: offline | online | disabled
  project_name: brl-torchrl
  exp_name: ${preset.name}  # run directory: generate_exp_name("classical", exp_name), unique per run
hydra:
  run:
    dir: ${output_dir}/${generate_exp_name:classical,${logger.exp_name}}
  sweep:
    dir: ${output_dir}
    subdir: ${generate_exp_name:classical,${logger.exp_name}}
  job:
    chdir: false
