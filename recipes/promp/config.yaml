# brl run promp [agent=promp|emaml] [env=point_robot|cheetah_vel] [key=value ...]
#   or: python recipes/promp/promp.py [-m] [key=value ...]   (Hydra: --help, --cfg job, multirun)
# Gradient-based meta-RL: ProMP (Rothfuss et al. 2019) and E-MAML (Stadie et al. 2018). Settings follow the
# ProMP reference's MuJoCo configuration (promp_run_mujoco.py) unless a comment says otherwise; the
# env files scale the meta-batch to this 2-core machine.
defaults:
  - env: point_robot
  - _self_
agent: promp              # promp (LVC inner step, clipped outer objective + KL penalty) | emaml (VPG inner
                          #   step, the same clipped outer objective, E-MAML's exploration term)
seed: 0
device: cpu
threads: 1                # torch intra-op threads
time_limit_minutes: null  # stop training (and evaluate) after this much training wall time
policy:                   # Gaussian MLP, state-independent learnt log-std (ProMP: (64, 64) tanh, std 1)
  layers: [64, 64]
  activation: tanh
  init_log_std: 0.0
  distribution: normal    # normal (actions clipped to the env's bounds) | tanh_normal
inner:                    # the adaptation: policy-gradient steps on each task's first-episode data
  lr: 0.1                 # ProMP: inner_lr 0.1
  steps: 1                # ProMP: num_inner_grad_steps 1
  first_order: false      # true: drop the second-order terms (FOMAML-style)
outer:                    # the meta-update, on one meta-batch
  lr: 1.0e-3              # Adam (ProMP: learning_rate 1e-3)
  steps: 5                # optimisation steps per meta-batch (ProMP: num_promp_steps 5)
  clip_epsilon: 0.3       # ProMP: clip_eps 0.3
  kl_coef: 5.0e-4         # promp: KL penalty on the pre-update policy (ProMP: init_inner_kl_penalty, fixed)
  exploration_coef: 0.1   # emaml: weight of the exploration term (1.0 collapsed on the sparse point robot: zero
                          #   return from 8e4 frames on, docs/gradient_meta.md; 0.1 and 0 learn)
  max_grad_norm: null     # clip the meta-gradient's norm (null: no clipping, as the reference)
advantage:                # discounted return minus a linear feature baseline fitted per task, GAE lambda 1
  gamma: 0.99             # ProMP: discount 0.99
  baseline: linear        # linear | none
  normalize: true         # standardised per task (ProMP: normalize_adv)
eval:
  interval: 25            # meta-iterations between evaluations
  tasks: 64               # fresh tasks per periodic evaluation (one trial each)
  final_tasks: 256        # tasks of the final evaluation (the reported figures; variBAD's recipe: 256)
  rollouts_per_task: 1    # episode-1 trajectories the adaptation sees per task (1: variBAD's protocol, one
                          #   trial; the paper adapts on 20)
  exploration: random     # episodes after the adaptation: random (the meta-trained stochastic policy) |
                          #   deterministic (its mean); episode 1 is always sampled (it is the adaptation data)
progress: true
plot: true
output_dir: runs/promp
logger:
  backend: wandb          # wandb | csv | tensorboard | none
  mode: offline
  project_name: brl-torchrl
  exp_name: ${agent}-${env.label}-seed${seed}
hydra:
  run:
    dir: ${output_dir}/${generate_exp_name:promp,${logger.exp_name}}
  sweep:
    dir: ${output_dir}
    subdir: ${generate_exp_name:promp,${logger.exp_name}}
  job:
    chdir: false
