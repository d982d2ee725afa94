# @package _global_
# The MuJoCo meta-task ant_dir_reference (the reference implementation's AntDir, see env/ant_dir.yaml) with
# ant_dir's settings and its own name.
defaults:
  - ant_dir
  - _self_
env:
  name: ant_dir_reference
  label: ant_dir_reference
