# Two-armed Bernoulli bandits with uniform priors: Bayes-optimal DP against the exact values.
name: bandit
experiments:
  - name: bandit-2arm-T10
    domain: bernoulli_bandit
    steps: 10
    runs: 20000
    discount: 0.95
    agents: [bayes_optimal, {name: gittins, gamma: 0.95}, thompson, ucb1]
    published:
      bayes_optimal: {value: 6.021786, source: "exact DP (anchors)"}
  - name: bandit-2arm-T20
    domain: bernoulli_bandit
    steps: 20
    runs: 20000
    discount: 0.95
    agents: [bayes_optimal, {name: gittins, gamma: 0.95}, thompson, ucb1]
    published:
      bayes_optimal: {value: 12.431265, source: "exact DP (anchors)"}
  - name: bandit-2arm-T50
    domain: bernoulli_bandit
    steps: 50
    runs: 20000
    discount: 0.95
    agents: [bayes_optimal, {name: gittins, gamma: 0.95}, thompson, ucb1]
    published:
      bayes_optimal: {value: 31.996712, source: "exact DP (anchors)"}
