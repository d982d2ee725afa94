# brl run rl2 [env=gridworld|gridworld3] [key=value ...]: the variBAD recipe with agent=rl2
#   or: python recipes/rl2/rl2.py [-m] [key=value ...]   (Hydra: --help, --cfg job, multirun)
defaults:
  - meta_ppo
  - _self_
agent: rl2
output_dir: runs/rl2
hydra:
  searchpath:
    - pkg://brl_recipes.varibad
  run:
    dir: ${output_dir}/${generate_exp_name:rl2,${logger.exp_name}}
  sweep:
    dir: ${output_dir}
    subdir: ${generate_exp_name:rl2,${logger.exp_name}}
  job:
    chdir: false
