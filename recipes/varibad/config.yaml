# brl run varibad [agent=varibad|rl2|oracle|belief_oracle] [env=gridworld|gridworld3] [key=value ...]
#   or: python recipes/varibad/varibad.py [-m] [key=value ...]   (Hydra: --help, --cfg job, multirun)
defaults:
  - meta_ppo
  - _self_
agent: varibad
output_dir: runs/varibad
hydra:
  run:
    dir: ${output_dir}/${generate_exp_name:varibad,${logger.exp_name}}
  sweep:
    dir: ${output_dir}
    subdir: ${generate_exp_name:varibad,${logger.exp_name}}
  job:
    chdir: false
