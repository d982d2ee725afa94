# brl run pearl [env=point_robot|point_robot_varibad|cheetah_vel|gridworld] [algo.total_frames=N] [key=value ...]
#   or: python recipes/pearl/pearl.py [-m] [key=value ...]   (Hydra: --help, --cfg job, multirun)
# Defaults follow the PEARL reference implementation (oyster); each env/*.yaml sets its family's values.
# Deviations, all envs: TorchRL's SAC v2 (twin Q-networks with target Q-networks, no value network; the
# reference trains a value network), one Adam optimiser per parameter group, the prior N(0, I) multiplied
# into the posterior (network.prior_in_posterior=false: the reference's product of the factors alone),
# and the first trajectory of a posterior collection phase also drawn from the posterior.
defaults:
  - _self_
  - env: point_robot
seed: 0
device: cpu
threads: 1                # torch intra-op threads
env:
  label: ${env.name}
  size: null              # gridworld side (gridworld only)
  variant: null           # point robot: varibad | borel | pearl
  reward: sparse          # point robot: sparse | dense (the context's reward; see algo.critic_reward)
  task: {}                # task-distribution parameters (cheetah_vel: low, high; point robot: goal_radius)
  xml_file: null          # MuJoCo families: a model file instead of gymnasium's asset
  threads: null           # MuJoCo families: physics threads (null: one per core)
  train_tasks: 100        # tasks drawn for training (the gridworld and PEARL's point robot have their own lists)
  test_tasks: 30          # tasks drawn for evaluation
network:
  layers: [300, 300, 300]         # actor and the two critics
  encoder_layers: [200, 200, 200] # context encoder (one Gaussian factor per transition)
  latent_dim: 5
  next_observation: false         # s' in the context (the reference: only where the reward depends on it alone)
  prior_in_posterior: true
algo:
  total_frames: 1.0e6     # environment frames, the initial collection included
  meta_batch: 16          # tasks per gradient step
  initial_steps: 2000     # per training task, z from the prior, before the first update
  tasks_per_iteration: 5  # training tasks collected on per iteration
  prior_steps: 400        # per task and iteration: z from the prior, into the RL and context buffers
  posterior_steps: 0      #   z from the posterior of the task's context buffer, into both
  extra_rl_steps: 600     #   z from the posterior, into the RL buffer only
  updates_per_iteration: 2000
  batch_size: 256         # RL transitions per task and step
  context_batch: 100      # context transitions per task and step
  buffer_size: 1000000    # transitions per task
  gamma: 0.99
  target_tau: 0.005
  lr: 3.0e-4              # actor and critics
  context_lr: 3.0e-4
  reward_scale: 5.0
  alpha: 1.0              # SAC's entropy weight (fixed, or its initial value with target_entropy)
  target_entropy: null    # null: alpha fixed (the reference: reward_scale sets the entropy's weight); a number: alpha learnt
  kl_weight: 0.1
  critic_reward: reward   # reward | dense_reward (the point robot's dense reward, as the reference's sparse task)
eval:
  interval: 5             # iterations between evaluations on every test task
  trials: 1               # trials per test task and protocol
  prior_episodes: 2       # PEARL's protocol: the first trajectories with prior samples (reference: 2)
  pearl_episodes: 3       #   trajectories per test task
time_limit_minutes: null  # stop training (and evaluate) after this wall time
progress: true
plot: true
output_dir: runs/pearl
logger:
  backend: wandb          # wandb | csv | tensorboard | none
  mode: offline
  project_name: brl-torchrl
  exp_name: pearl-${env.label}-seed${seed}
hydra:
  run:
    dir: ${output_dir}/${generate_exp_name:pearl,${logger.exp_name}}
  sweep:
    dir: ${output_dir}
    subdir: ${generate_exp_name:pearl,${logger.exp_name}}
  job:
    chdir: false
