# brl run borel [stage=collect|vae|relabel|train|eval|all] [relabel.enabled=true|false] [inputs.X=PATH] ...
#   or: python recipes/borel/borel.py [-m] [key=value ...]   (Hydra: --help, --cfg job, multirun)
# Defaults follow the BOReL reference's gridworld configuration (collection, VAE and offline stages);
# env=point_robot (env/point_robot.yaml) sets the reference's sparse point robot configuration.
defaults:
  - _self_                # these values first: an env option (env/*.yaml) changes them for its family
  - env: gridworld
stage: all                # collect | vae | relabel | train | eval | all (the stages in order) | online
seed: 0
device: cpu
threads: 1                # torch intra-op threads
env:
  name: gridworld
  size: 5
  horizon: 15
  episodes: 4
  train_tasks: 80         # point robot: goals collected (the gridworld collects all 21 goal cells)
  eval_tasks: 20          # point robot: evaluation goals, evenly spaced on the semicircle
inputs:                   # a stage run alone reads its predecessor's output by path (its manifest names the rest)
  dataset: null           #   vae, relabel: the collected dataset
  vae: null               #   relabel, eval: the VAE stage's folder
  hyper_dataset: null     #   train: the state-relabelled dataset
  policy: null            #   eval: the train stage's folder
collect:                  # one DQN per task, trained on that task's trial env alone; the dataset is its whole buffer
  path: null              # where the dataset goes (null: <run dir>/dataset); an unfinished one there is resumed
  trials_per_task: 510    # 10 initial random trials + 100 iterations x 5 (30 600 transitions per task)
  initial_trials: 10      # collected with uniformly random actions before any update
  trials_per_iteration: 5 # per task
  updates_per_iteration: 200
  batch_size: 256         # transitions per task and update
  layers: [16, 16]
  lr: 3.0e-4
  gamma: 0.99
  target_tau: 0.005
  eps_init: 1.0
  eps_end: 0.0
  eps_trials: 250         # trials per task over which epsilon anneals (50 iterations x 5)
  start: uniform          # uniform (random start cell, as the reference) | prior (the start cell)
  write_every: 10         # iterations between durable commits of the dataset (and of the collector's state)
  alpha: 0.01             # SAC's entropy coefficient (point robot)
vae:
  lr: 3.0e-4
  latent_dim: 5
  hidden_size: 64
  action_embedding: 0
  reward_embedding: 8
  state_embedding: 32
  decoder_layers: [32, 32]
  kl_weight: 0.05
  kl_to: previous
  batch_trials: 64        # 8 tasks x 8 trials in the reference
  updates: 3000
  elbo_subsample: null    # posteriors drawn per trial for the ELBO (null: every one, as the reference)
  decode_subsample: null  # steps decoded per posterior (null: every one)
  decode_task: false      # variBAD's task decoder beside the reward decoder: p(goal cell | m_t) (gridworld), or a
                          #   regression of the goal (point robot), trained at every step on the trial's own task
  state_input: coords     # the encoder's state input: coords (x, y) | cell (the cell's one-hot; gridworld only)
relabel:
  enabled: true           # reward relabelling while training the VAE (false: the "no relabelling" ablation)
  episodes: 2             # leading episodes of a trial replaced by another task's (2 of the gridworld's 4)
  policy_copies: 0        # reward-relabelled copies of every trial added to the offline RL data, state-relabelled
                          #   like the rest (0: the RL data are the collected trials alone, as the reference)
  policy_original: true   # keep the collected trials in the RL data beside the copies
train:                    # DQN on hyper-states (s, mean, logvar)
  loss: dqn               # dqn (double DQN) | cql (discrete CQL: TD loss + conservative term) | sac (point robot)
  cql_weight: 1.0         # cql: weight of the conservative term
  terminal: goal          # where Q-targets stop bootstrapping: goal (a transition reaching the goal, as the
                          #   reference) | trial_end (the trial's last step)
  layers: [64, 64]
  lr: 3.0e-4
  gamma: 0.99
  target_tau: 0.005
  tasks_per_batch: 16
  transitions_per_task: 256
  updates: 30000
  eval_interval: 2500     # updates between online evaluations
  alpha: 0.01             # SAC's entropy coefficient (point robot)
eval:
  extra_episodes: 2       # episodes beyond the trained k
online:                   # stage=online: off-policy variBAD (the vae and train groups' networks), trained online
  frames: 1.0e6           # environment frames
  num_envs: 16            # one trial each per iteration
  initial_trials: 320     # collected with uniformly random actions before any update
  buffer_trials: 10000
  vae_updates: 10         # ELBO steps per iteration (vae.batch_trials trials each)
  rl_updates: 50          # DQN steps per iteration
  rl_batch_trials: 16     # trials per DQN step (their hyper-states recomputed with the current encoder)
  eps_init: 1.0
  eps_end: 0.1
  eps_frames: 2.0e5       # frames over which epsilon anneals
  eval_interval: 20       # iterations between evaluations on every goal
  reward: env             # the policy's reward: env (the rewards collected) | belief_vae (R+, the VAE decoder's
                          #   expected reward under the posterior before each step) | belief_exact (R+ under
                          #   the exact goal posterior: oracle information, gridworld only; the reference's choice)
  belief: vae             # the policy's belief input: vae (the online VAE's (mu, logvar), variBAD) | decoded (the
                          #   VAE's reward decoder's heads at mu, normalised into a goal distribution over the cells:
                          #   coordinates that keep their meaning while the latent space moves; gridworld) | exact (the
                          #   exact goal posterior over the cells, no VAE: oracle information, gridworld only;
                          #   it separates what the RL learns from what the VAE's belief allows)
  kl_weight: null         # the online VAE's KL weight (null: vae.kl_weight, the offline VAE's; the reference's
                          #   online gridworld uses 1)
  belief_samples: 40      # posterior draws per transition for belief_vae's expectation
  belief_normalise: true  # belief_vae on the gridworld: each draw's Bernoulli heads as one goal distribution over
                          #   the cells (the gridworld has one goal; unused by the point robot's regression decoder)
progress: true
plot: true
output_dir: runs/borel
logger:
  backend: wandb          # wandb | csv | tensorboard | none
  mode: offline
  project_name: brl-torchrl
  exp_name: borel-${env.name}-rr${relabel.enabled}-seed${seed}
hydra:
  run:
    dir: ${output_dir}/${generate_exp_name:borel,${logger.exp_name}}
  sweep:
    dir: ${output_dir}
    subdir: ${generate_exp_name:borel,${logger.exp_name}}
  job:
    chdir: false
