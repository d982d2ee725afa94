# brl run rl2 [env=gridworld|gridworld3] [key=value ...]: the variBAD recipe with agent=rl2
hydra:
  searchpath:
    - pkg://brl_recipes.varibad
defaults:
  - meta_ppo
  - _self_
agent: rl2
output_dir: runs/rl2
