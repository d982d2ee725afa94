# @package _global_
# Hopper with random physics, the same task distribution as env/walker_rand_params.yaml; the reference
# implementation has no hopper configuration, so it takes the walker's settings (its random-physics sibling).
defaults:
  - walker_rand_params
  - _self_
env:
  name: hopper_rand_params
  label: hopper_rand_params
