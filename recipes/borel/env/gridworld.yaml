# @package _global_
# variBAD's 5x5 gridworld: the values of config.yaml (the BOReL reference's gridworld configuration).
env:
  name: gridworld
