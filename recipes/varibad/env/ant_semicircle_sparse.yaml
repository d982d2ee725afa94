# @package _global_
# The MuJoCo meta-task ant_semicircle_sparse with the cheetah-vel settings (env/cheetah_vel.yaml) and its own name.
defaults:
  - cheetah_vel
  - _self_
env:
  name: ant_semicircle_sparse
  label: ant_semicircle_sparse
