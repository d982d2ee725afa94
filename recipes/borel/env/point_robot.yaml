# @package _global_
# BOReL's sparse point robot: a 2-D point moves by 0.1 x clip(a, -1, 1); its goal lies on the unit
# semicircle (angle U[0, pi]); reward exactly 1 within 0.2 of the goal, else 0; 2 episodes of 60 steps per
# trial; the data are collected from random starts in [-1.5, 1.5] x [-0.5, 1.5], evaluation starts at (0, 0).
# The settings follow the BOReL reference's point-robot configurations (data collection, VAE, offline RL).
# Differences: the VAE takes vae.updates steps (the reference's 100 epochs are about 82 000) on a
# subsampled ELBO (50 posteriors x 60 decoded steps per trial instead of all 121 x 120: 5x cheaper per
# update on a CPU), and the offline SAC train.updates (the reference's 5000 x 1000 = 5e6 would take days).
env:
  name: point_robot
  horizon: 60
  episodes: 2
  train_tasks: 80
  eval_tasks: 20
collect:                  # one SAC per task (32-32, gamma 0.9, fixed alpha 0.01), 650 trials = 78 000 transitions
  trials_per_task: 650    # 50 initial random trials + 300 iterations x 2
  initial_trials: 50
  trials_per_iteration: 2
  updates_per_iteration: 500
  batch_size: 256
  layers: [32, 32]
  lr: 3.0e-4
  gamma: 0.9
  target_tau: 0.005
  alpha: 0.01
  eps_init: 0.0           # after the initial trials: the SAC policy's own samples, no uniform actions
  eps_end: 0.0
  eps_trials: 1
  start: uniform
vae:
  lr: 3.0e-4
  latent_dim: 5
  hidden_size: 128
  action_embedding: 16
  reward_embedding: 16
  state_embedding: 32
  decoder_layers: [32, 32]  # reward regression on (m, s'), squared error
  kl_weight: 0.05
  kl_to: previous
  batch_trials: 64        # 8 tasks x 8 trials in the reference
  updates: 10000
  elbo_subsample: 50
  decode_subsample: 60
relabel:
  episodes: 1             # episode 1 of 2 from another task's trial, its rewards recomputed for this goal
train:
  loss: sac
  terminal: goal          # reaching the goal ends the Q-target (the reference's terminal flag)
  layers: [128, 128]
  lr: 3.0e-4
  gamma: 0.9
  target_tau: 0.005
  alpha: 0.01
  tasks_per_batch: 16
  transitions_per_task: 256
  updates: 30000          # reference: 5000 iterations x 1000 updates
  eval_interval: 5000
eval:
  extra_episodes: 0
online:                   # stage=online: SAC on hyper-states and the VAE trained online (reference: 5 tasks x 5
  frames: 1.0e6           #   trials, 1000 SAC and 25 VAE updates per iteration, 4000 iterations)
  num_envs: 16
  initial_trials: 80
  buffer_trials: 10000
  vae_updates: 25
  rl_updates: 250
  rl_batch_trials: 16
  eps_init: 0.0           # after the initial trials: SAC's own samples
  eps_end: 0.0
  eval_interval: 20
