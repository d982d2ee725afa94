# brl run planning [key=value ...]  -- exact solutions of every shipped domain.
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
output_dir: runs/planning # planning.csv is written here
logger:
  backend: wandb          # wandb | csv | tensorboard | none
  mode: offline           # wandb only: offline | online | disabled
  project: brl-torchrl
  dir: runs
