# Poupart, Vlassis, Hoey & Regan (2006), Chain with tied / semi / full priors, 1000 steps.
name: poupart2006
experiments:
  - name: chain-tied
    domain: chain
    domain_kwargs: {prior: tied, alpha: 1.0}
    steps: 1000
    runs: 100
    discount: 0.95
    published:
      beetle: {value: 3650, source: "Poupart et al. 2006 (±41)"}
    agents:
      - exploit
      - {name: beb, beta: 20.0}
      - {name: mbie_eb, beta: 5.0}
      - {name: psrl, schedule: steps, every: 5}
      - ucrl2
      - {name: q_learning, epsilon: 0.1, lr: 0.1}
      - {name: bql, selection: vpi}
      - {name: beetle}
  - name: chain-semi
    domain: chain
    domain_kwargs: {prior: semi, alpha: 1.0}
    steps: 1000
    runs: 100
    discount: 0.95
    agents:
      - exploit
      - {name: beb, beta: 20.0}
      - {name: mbie_eb, beta: 5.0}
      - {name: psrl, schedule: steps, every: 5}
      - ucrl2
      - {name: q_learning, epsilon: 0.1, lr: 0.1}
      - {name: bql, selection: vpi}
      - {name: beetle, max_degree: 6, num_points: 100, num_iterations: 40}
  - name: chain-full
    domain: chain
    domain_kwargs: {prior: full, alpha: 1.0}
    steps: 1000
    runs: 100
    discount: 0.95
    agents:
      - exploit
      - {name: beb, beta: 20.0}
      - {name: mbie_eb, beta: 5.0}
      - {name: psrl, schedule: steps, every: 5}
      - ucrl2
      - {name: q_learning, epsilon: 0.1, lr: 0.1}
      - {name: bql, selection: vpi}
references:
  - {experiment: chain-tied, label: "optimal", value: 3677, source: "Poupart et al. 2006"}
  - {experiment: chain-tied, label: "discrete POMDP", value: 3661, source: "Poupart et al. 2006 (±27)"}
