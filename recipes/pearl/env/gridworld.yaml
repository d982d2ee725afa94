# @package _global_
# variBAD's 5x5 gridworld (4 episodes of 15 steps per trial, the goal uniform over 21 cells; actions
# discrete: TorchRL's discrete SAC). Every goal cell is a training and a test task. Not in the PEARL paper:
# the settings are ours, sized like the point robot's (short episodes, sparse reward).
env:
  name: gridworld
  label: gridworld5
  size: 5
  horizon: 15
  episodes: 4
  train_tasks: null
  test_tasks: null
network:
  layers: [64, 64]
  encoder_layers: [64, 64]
  next_observation: true  # the reward is paid for the cell reached
algo:
  total_frames: 2.0e5
  initial_steps: 150
  tasks_per_iteration: 7
  prior_steps: 30
  posterior_steps: 120
  extra_rl_steps: 0
  updates_per_iteration: 200
  context_batch: 64
  meta_batch: 16
  gamma: 0.95
  reward_scale: 10.0
  kl_weight: 1.0
eval:
  prior_episodes: 1
  pearl_episodes: 4
