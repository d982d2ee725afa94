# brl run varibad [agent=varibad|rl2|oracle|belief_oracle] [env=gridworld|gridworld3] [key=value ...]
defaults:
  - meta_ppo
  - _self_
agent: varibad
output_dir: runs/varibad
