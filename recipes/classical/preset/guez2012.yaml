# Guez, Silver & Dayan (2012) domains: 1000-step totals (the maze: 20 000 steps).
# BEB's beta is tuned per domain for this full Dirichlet(1/|S|) prior (sweep in docs/classical.md):
# 1.0 on Double-loop, 0.25 on Grid5, 0.05 on Grid10 (beta 1 over-explores the grids: 49 / 4.7).
name: guez2012
experiments:
  - name: double-loop
    domain: double_loop
    belief: full
    belief_alpha: 0.1111
    steps: 1000
    runs: 20
    discount: 0.95
    agents: [exploit, {name: beb, beta: 1.0}, {name: mbie_eb, beta: 1.0}, {name: psrl, schedule: steps, every: 10},
             {name: bamcp, num_simulations: 1000, exploration: 3.0},
             {name: bfs3, depth: 40, branching: 10, budget: 1000}, {name: bql, selection: vpi}]
    published:
      beb: {value: 386, source: "Guez et al. 2012 (approx.)"}
      bamcp: {value: 387.6, source: "Guez et al. 2012 (approx.)"}
      bfs3: {value: 382, source: "Guez et al. 2012 (approx.)"}
  - name: grid5
    domain: grid5
    belief: full
    belief_alpha: 0.04
    steps: 1000
    runs: 20
    discount: 0.95
    agents: [exploit, {name: beb, beta: 0.25}, {name: mbie_eb, beta: 1.0}, {name: psrl, schedule: steps, every: 10},
             {name: bamcp, num_simulations: 1000, exploration: 3.0}]
    published:
      beb: {value: 67.5, source: "Guez et al. 2012 (approx.)"}
  # the paper's prior for the grids: the sparse Dirichlet-multinomial (alpha 0.2, support sizes k^-2); BAMCP
  # reaches the paper's band at about 3000 simulations per step, BEB (beta 0.25, planning on this prior's
  # posterior mean) at once: 74.8 / 9.5 on Grid5 / Grid10 (docs/classical.md)
  - name: grid5-sparse
    domain: grid5
    belief: sparse
    belief_alpha: 0.2
    sparse_beta: 2.0
    steps: 1000
    runs: 20
    discount: 0.95
    agents: [exploit, {name: beb, beta: 0.25}, {name: psrl, schedule: steps, every: 10},
             {name: bamcp, num_simulations: 1000, exploration: 3.0}]
    published:
      beb: {value: 67.5, source: "Guez et al. 2012 (approx.)"}
      bamcp: {value: 72.9, source: "Guez et al. 2012 (approx.)"}
  - name: grid10-sparse
    domain: grid10
    belief: sparse
    belief_alpha: 0.2
    sparse_beta: 2.0
    steps: 1000
    runs: 20
    discount: 0.95
    agents: [exploit, {name: beb, beta: 0.25}]
    published:
      beb: {value: 10, source: "Guez et al. 2012 (approx.)"}
  - name: grid10
    domain: grid10
    belief: full
    belief_alpha: 0.01
    steps: 1000
    runs: 10
    discount: 0.95
    agents: [exploit, {name: beb, beta: 0.05}, {name: psrl, schedule: steps, every: 10}]
    published:
      beb: {value: 10, source: "Guez et al. 2012 (approx.)"}
  - name: dearden-maze
    domain: dearden_maze
    steps: 20000
    runs: 10
    discount: 0.95
    agents: [exploit, {name: beb, beta: 1.0}, {name: psrl, schedule: steps, every: 20}]
    published:
      beb: {value: 185, source: "Guez et al. 2012 (approx.)"}
references:
  - {experiment: grid10, label: "BAMCP", value: 32.7, source: "Guez et al. 2012 (approx.)"}
  - {experiment: dearden-maze, label: "BAMCP", value: 965, source: "Guez et al. 2012 (approx.)"}
