# brl run planning [key=value ...]  -- exact solutions of every shipped domain.
#   or: python recipes/planning/planning.py [-m] [key=value ...]   (Hydra: --help, --cfg job, multirun)
domains:
  - chain
  - double_loop
  - grid5
  - grid10
  - dearden_maze
  - riverswim
  - russell_norvig
  - taxi
  - varibad_gridworld
  - bernoulli_bandit
  - generalised_chain
  - generalised_double_loop
  - bbrl_grid
  - random_dirichlet_mdp
epsilon: 1.0e-10          # tolerance of value iteration (sup-norm rule) and relative VI
num_sampled_tasks: 500    # tasks drawn from distribution-only domains for oracle means
seed: 0
device: cpu
output_dir: runs/planning # each run writes planning.csv into its own <output_dir>/<exp_name>/
logger:
  backend: wandb          # wandb | csv | tensorboard | none
  mode: offline           # wandb only: offline | online | disabled
  project_name: brl-torchrl
  exp_name: domains       # run directory: generate_exp_name("planning", exp_name), unique per run
hydra:
  run:
    dir: ${output_dir}/${generate_exp_name:planning,${logger.exp_name}}
  sweep:
    dir: ${output_dir}
    subdir: ${generate_exp_name:planning,${logger.exp_name}}
  job:
    chdir: false
