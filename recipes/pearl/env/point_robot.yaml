# @package _global_
# PEARL's sparse point robot: 100 goals evenly spaced on the unit semicircle (80 train / 20 test), start
# (0, 0), 20 steps, reward 1 - |s' - g| within 0.2 of the goal; the critic learns from the dense reward
# -|s' - g|, the context holds the sparse one (the reference's sparse-point-robot configuration).
env:
  name: point_robot
  label: point_robot_pearl
  variant: pearl
  horizon: 20
  episodes: 3
  train_tasks: null
  test_tasks: null
algo:
  total_frames: 2.0e5
  initial_steps: 200
  tasks_per_iteration: 10
  prior_steps: 100
  posterior_steps: 900
  extra_rl_steps: 0
  updates_per_iteration: 1000
  context_batch: 1024
  gamma: 0.9
  reward_scale: 100.0
  kl_weight: 1.0
  critic_reward: dense_reward
eval:
  prior_episodes: 5       # the reference's num_exp_traj_eval
  pearl_episodes: 6
