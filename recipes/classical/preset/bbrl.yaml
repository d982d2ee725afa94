# Castronovo et al. (2016) BBRL: 500 MDPs from the test distribution, γ 0.95, 250 steps,
# score = mean discounted return; accurate and inaccurate priors.
name: bbrl
experiments:
  - name: generalised_chain-accurate
    domain: generalised_chain
    domain_kwargs: {accurate: true}
    criterion: discounted
    steps: 250
    runs: 500
    discount: 0.95
    agents: [random, exploit, {name: beb, beta: 1.0}, {name: psrl, schedule: steps, every: 10}, {name: q_learning, epsilon: 0.1, lr: 0.1},
             {name: bamcp, num_simulations: 100, exploration: 3.0}, {name: bfs3, depth: 10, branching: 5, budget: 20}]
  - name: generalised_chain-inaccurate
    # the inaccurate prior allows transitions the test MDPs lack; where the reward depends on the
    # successor, such a transition is taken to pay 0 (an assumption: the domain does not define it)
    unknown_reward: 0.0
    domain: generalised_chain
    domain_kwargs: {accurate: false}
    criterion: discounted
    steps: 250
    runs: 500
    discount: 0.95
    agents: [random, exploit, {name: beb, beta: 1.0}, {name: psrl, schedule: steps, every: 10}, {name: q_learning, epsilon: 0.1, lr: 0.1},
             {name: bamcp, num_simulations: 100, exploration: 3.0}, {name: bfs3, depth: 10, branching: 5, budget: 20}]
  - name: generalised_double_loop-accurate
    domain: generalised_double_loop
    domain_kwargs: {accurate: true}
    criterion: discounted
    steps: 250
    runs: 500
    discount: 0.95
    agents: [random, exploit, {name: beb, beta: 1.0}, {name: psrl, schedule: steps, every: 10}, {name: q_learning, epsilon: 0.1, lr: 0.1},
             {name: bamcp, num_simulations: 100, exploration: 3.0}, {name: bfs3, depth: 10, branching: 5, budget: 20}]
  - name: generalised_double_loop-inaccurate
    # the inaccurate prior allows transitions the test MDPs lack; where the reward depends on the
    # successor, such a transition is taken to pay 0 (an assumption: the domain does not define it)
    unknown_reward: 0.0
    domain: generalised_double_loop
    domain_kwargs: {accurate: false}
    criterion: discounted
    steps: 250
    runs: 500
    discount: 0.95
    agents: [random, exploit, {name: beb, beta: 1.0}, {name: psrl, schedule: steps, every: 10}, {name: q_learning, epsilon: 0.1, lr: 0.1},
             {name: bamcp, num_simulations: 100, exploration: 3.0}, {name: bfs3, depth: 10, branching: 5, budget: 20}]
  - name: bbrl_grid-accurate
    domain: bbrl_grid
    domain_kwargs: {accurate: true}
    criterion: discounted
    steps: 250
    runs: 500
    discount: 0.95
    agents: [random, exploit, {name: beb, beta: 1.0}, {name: psrl, schedule: steps, every: 10}, {name: q_learning, epsilon: 0.1, lr: 0.1},
             {name: bamcp, num_simulations: 100, exploration: 3.0}, {name: bfs3, depth: 10, branching: 5, budget: 20}]
  - name: bbrl_grid-inaccurate
    # the inaccurate prior allows transitions the test MDPs lack; where the reward depends on the
    # successor, such a transition is taken to pay 0 (an assumption: the domain does not define it)
    unknown_reward: 0.0
    domain: bbrl_grid
    domain_kwargs: {accurate: false}
    criterion: discounted
    steps: 250
    runs: 500
    discount: 0.95
    agents: [random, exploit, {name: beb, beta: 1.0}, {name: psrl, schedule: steps, every: 10}, {name: q_learning, epsilon: 0.1, lr: 0.1},
             {name: bamcp, num_simulations: 100, exploration: 3.0}, {name: bfs3, depth: 10, branching: 5, budget: 20}]
