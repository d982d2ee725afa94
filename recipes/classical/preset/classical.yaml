# The short default protocol (about a minute on 2 cores): one experiment per family.
name: classical
experiments:
  - name: chain-full
    domain: chain
    domain_kwargs: {prior: full, alpha: 0.2}
    steps: 1000
    runs: 20
    discount: 0.95
    agents:
      - exploit
      - {name: beb, beta: 20.0}
      - {name: mbie_eb, beta: 5.0}
      - {name: psrl, schedule: steps, every: 5}
      - {name: q_learning, epsilon: 0.1, lr: 0.1}
    published:
      optimal: {value: 3677, source: "Poupart et al. 2006 (optimal)"}
  - name: riverswim-no-reset
    domain: riverswim
    belief: full
    belief_alpha: 0.1667
    criterion: regret
    steps: 2000
    runs: 10
    discount: 0.95
    agents:
      - {name: psrl, schedule: steps, every: 20}
      - ucrl2
  - name: double-loop
    domain: double_loop
    belief: full
    belief_alpha: 0.1111
    steps: 1000
    runs: 10
    discount: 0.95
    agents:
      - exploit
      - {name: beb, beta: 1.0}
      - {name: psrl, schedule: steps, every: 10}
    published:
      beb: {value: 386, source: "Guez et al. 2012 (approx.)"}
  - name: bandit-2arm-T10
    domain: bernoulli_bandit
    steps: 10
    runs: 4000
    discount: 0.9
    agents: [bayes_optimal, {name: gittins, gamma: 0.9}, thompson, ucb1]
    published:
      bayes_optimal: {value: 6.021786, source: "exact DP (anchors)"}
