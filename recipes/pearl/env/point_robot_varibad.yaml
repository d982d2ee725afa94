# @package _global_
# variBAD's sparse point robot (goal angle U[0, pi], 3 episodes of 100 steps, reward 1 - |s' - g| within 0.2
# of the goal), with PEARL's sparse-point-robot settings: the critic on the dense reward, reward scale 100,
# KL weight 1; 100 training and 30 test goals drawn from the goal distribution.
env:
  name: point_robot
  label: point_robot_varibad
  variant: varibad
  horizon: 100
  episodes: 3
algo:
  total_frames: 1.0e6
  initial_steps: 200
  tasks_per_iteration: 10
  prior_steps: 200
  posterior_steps: 800
  extra_rl_steps: 0
  updates_per_iteration: 1000
  context_batch: 1024
  gamma: 0.9
  reward_scale: 100.0
  kl_weight: 1.0
  critic_reward: dense_reward
eval:
  prior_episodes: 1
  pearl_episodes: 3
