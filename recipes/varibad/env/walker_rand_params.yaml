# @package _global_
# The MuJoCo meta-task walker_rand_params with the cheetah-vel settings (env/cheetah_vel.yaml) and its own name.
defaults:
  - cheetah_vel
  - _self_
env:
  name: walker_rand_params
  label: walker_rand_params
