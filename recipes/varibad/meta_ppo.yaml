# Shared config of the meta-RL PPO recipes (varibad, rl2). Defaults follow the reference
# implementation's gridworld configuration, with 32 parallel sub-envs instead of 16
# (cheaper per frame on this machine) and 8 PPO minibatches instead of 4, so that minibatches keep
# the reference's size (240 frames) and PPO takes as many steps per frame as the reference.
# Names follow TorchRL's sota-implementations/ppo configs where they mean the same
# (collector.total_frames, loss.clip_epsilon, loss.gamma, optim.lr, logger.exp_name, ...).
defaults:
  - _self_                # these values first: an env option (env/*.yaml) may change them for its family
  - env: gridworld
agent: varibad            # varibad | rl2 | oracle | belief_oracle | average
seed: 0
device: cpu
threads: 1                # torch intra-op threads (small nets: 1 is fastest)
env:
  num_envs: 32            # parallel sub-envs; one whole trial each per collected batch
  label: ${env.name}      # the env's part of run names
  size: null              # gridworld side (gridworld only)
  variant: null           # point robot: varibad | borel | pearl
  reward: sparse          # point robot: sparse | dense
  task: {}                # task-distribution parameters (cheetah_vel: low, high; ant_goal: radius; point robot: goal_radius; ...)
  xml_file: null          # MuJoCo families: a model file instead of gymnasium's asset
  threads: null           # MuJoCo families: physics threads (null: one per core)
collector:
  total_frames: 2.0e7     # training frame budget (reference: 2e7); frames_per_batch = env.num_envs x trial length
  workers: 1              # collection processes; > 1 needs backend multiprocess or distributed
  backend: local          # local (this process) | multiprocess (MultiSyncCollector) | distributed (torch.distributed)
  launcher: mp            # distributed only: mp (processes on this machine, loopback) | submitit (SLURM)
  noisy_first_episodes: 0.0 # share of sub-envs whose first episode acts at random w.p. noisy_epsilon per step
  noisy_epsilon: 0.5        #   (left out of PPO; the trials' later episodes are trained on): 0 = off
                            #   (the 5x5 gridworld sets 0.25 for agent=varibad: env/gridworld.yaml)
time_limit_minutes: null  # stop training (and evaluate) after this wall time
network:
  layers: [32, 32]        # actor and critic hidden layers
  activation: tanh
  state_embedding: 0      # policy input embeddings (Linear + embedding_activation; 0: raw input)
  latent_embedding: 0     #   of the state, and of the belief (mean, logvar) or task
  normalize_inputs: false # policy inputs normalised by running moments
  embedding_activation: relu # of the two embeddings (the reference: the policy's activation, tanh)
  init: default           # default (PyTorch's) | normc (the reference's: normc hidden layers, logits x 0.01)
  distribution: tanh_normal # continuous actions: tanh_normal (squashed into the bounds) | normal (unbounded
                          #   Gaussian, the reference's: the point robot clips, MuJoCo clamps its controls)
optim:
  lr: 7.0e-4
  eps: 1.0e-8
  max_grad_norm: 0.5
  anneal_lr: false        # PPO's lr linearly to 0 over the run (frames or time limit, whichever is nearer)
loss:
  ppo_epochs: 2
  minibatches: 8            # minibatches per epoch (reference: 4 of 16 envs x 60 steps = 240 frames each)
  clip_epsilon: 0.05
  entropy_coef: 0.01
  entropy_coef_episodes: null # one entropy coefficient per inner episode, e.g. [0.05, 0.01]: episode 1 0.05, the
                            #   later ones 0.01 (the list's last value); null: entropy_coef for every episode
  entropy_coef_episodes_end: null # e.g. [0.01, 0.01]: each coefficient above moves linearly to this one over
                                  #   the run (frames or time limit, as optim.anneal_lr); null: constant
  critic_coef: 0.5
  loss_critic_type: smooth_l1
  clip_value: null          # the critic's prediction moves at most this far from the collected one per update (reference: 0.05, off here)
  normalize_advantage: true
  gamma: 0.95
  gae_lambda: 0.95
  gae_cut_inner: false      # true: the reference's time limits (GAE's trace cut at every inner-episode end, that step's advantage 0)
  normalize_rewards: false  # PPO sees rewards / running std of discounted returns (the VAE the raw ones)
vae:
  lr: 1.0e-3
  latent_dim: 5
  hidden_size: 64
  action_embedding: 0
  reward_embedding: 8
  state_embedding: 8
  reward_decoder: multihead   # multihead (one Bernoulli per cell) | regression (on s, a, s')
  decoder_inputs: [next_state]  # regression decoder's inputs besides m: state, action, next_state
  decoder_layers: [32, 32]
  decode_reward: true         # false: no reward decoder (the reference's walker decodes the states instead)
  decode_state: false
  state_decoder_layers: null  # the state decoder's hidden layers (null: decoder_layers)
  decode_task: false
  kl_weight: 0.01
  kl_to: previous             # previous posterior | prior (standard normal)
  kl_trials: mean             # the KL averaged over a batch's trials, like the decodes | sum: summed over them (the
                              #   reference's reduction: its KL weighs vae.batch_trials times more)
  elbo_subsample: null        # ELBO terms per trial (null: all T+1)
  decode_subsample: null      # decoded timesteps per ELBO term (null: all T)
  tbptt: null                 # truncated backpropagation through the encoder, in steps (null: whole trial)
  rescale_subsamples: true    # subsampled ELBO sums rescaled to estimate the full ones | false: as drawn (the
                              #   reference's: the KL then weighs T / decode_subsample times more)
  max_grad_norm: null         # clip the encoder's and the decoders' gradient norms, each (null: no clipping)
  buffer_trials: 10000
  batch_trials: 25
  updates: 3                  # VAE updates per PPO update
rl2:
  hidden_size: 64
  state_embedding: 8
  reward_embedding: 8
  action_embedding: 0
  feature_layer: 0            # the policy reads relu(Linear(h, F)) of the GRU's state h (0: h itself)
  state_to_policy: true       #   and the state beside it (the reference's continuous RL²: F 256, no state)
eval:
  interval: 50                # iterations between evaluations
  trials: 256                 # tasks per periodic evaluation
  final_trials: 2000          # tasks of the final evaluation (the reported figures)
  extra_episodes: 2           # episodes beyond the trained k, to show generalisation
  exploration: deterministic  # deterministic (mode) | random (sampled actions)
checkpoint:
  interval: 500               # iterations between checkpoints (and one at the end)
resume: null                  # path of a checkpoint to continue from (the resumed run gets its own run dir)
progress: true
plot: true
output_dir: runs/varibad      # each run writes into its own <output_dir>/<exp_name>/
logger:
  backend: wandb              # wandb | csv | tensorboard | none
  mode: offline               # wandb only: offline | online | disabled
  project_name: brl-torchrl
  exp_name: ${agent}-${env.label}-seed${seed}  # run dir: generate_exp_name(recipe, exp_name)
