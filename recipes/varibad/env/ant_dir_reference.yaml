# @package _global_
# The MuJoCo meta-task ant_dir_reference with the cheetah-vel settings (env/cheetah_vel.yaml) and its own name.
defaults:
  - cheetah_vel
  - _self_
env:
  name: ant_dir_reference
  label: ant_dir_reference
