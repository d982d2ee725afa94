# @package _global_
# The MuJoCo meta-task cheetah_dir with the cheetah-vel settings (env/cheetah_vel.yaml) and its own name.
defaults:
  - cheetah_vel
  - _self_
env:
  name: cheetah_dir
  label: cheetah_dir
