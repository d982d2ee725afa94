# @package _global_
# The MuJoCo meta-task ant_dir with the cheetah-vel settings (env/cheetah_vel.yaml) and its own name; the
# Ant falls (its torso's height leaves [0.2, 1.0]), which ends the episode early, so a trial can be shorter
# than 400 steps (variBAD's VAE learns from each batch row's first trial). PPO's minibatches are
# those of the reference's ant-dir configurations: variBAD 3 200 frames (2 of a 16 x 400 batch), RL² 800
# (16 of 32 x 400), the oracle 1 600 (4).
defaults:
  - cheetah_vel
  - _self_
env:
  name: ant_dir
  label: ant_dir
loss:
  minibatches: "${for_agent:${agent},{rl2: 16, oracle: 4},2}"
