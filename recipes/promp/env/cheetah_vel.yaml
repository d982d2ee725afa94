# @package _global_
# HalfCheetahVel: run at a target velocity v* ~ U[0, 3]; reward -|v_x - v*| - 0.05 |a|^2; trials of 2 episodes
# of 200 steps (episode 1: pre-update data, episode 2: the adapted policy). Meta-batch: 20 tasks x 1
# trajectory (the paper: 40 x 20 of 200 steps; MuJoCo at ~5 000 steps/s on one core): 8 000 frames per
# meta-iteration.
env:
  name: cheetah_vel
  label: cheetah_vel
  variant: null
  horizon: 200
  episodes: 2
  reward: sparse          # (point robot only)
  task: {}
  xml_file: null
  threads: 1              # MuJoCo physics threads (one core)
meta:
  tasks_per_batch: 20
  rollouts_per_task: 1
  total_frames: 2.0e6     # variBAD's docs/continuous.md budget
