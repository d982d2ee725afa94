# @package _global_
# The MuJoCo meta-task hopper_rand_params with the cheetah-vel settings (env/cheetah_vel.yaml) and its own name.
defaults:
  - cheetah_vel
  - _self_
env:
  name: hopper_rand_params
  label: hopper_rand_params
