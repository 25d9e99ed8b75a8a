name: selection_swimmer
description: >-
  Figure 4, agent selection, Swimmer-v4, N = 8, FedNPG-ADMM: the server draws 100%, 75% and
  50% of the agents each round (8, 6, 4); agents left out take the dual update and keep
  their last y_i in the average (docs/algorithm.md, "Agent selection"). The 100% runs are
  the very runs of table2_swimmer at N = 8 (same settings, run once). cpu budget cuts: 150
  iterations instead of 1000, seeds 0-2 instead of 0-9.
  horizon budget: the paper's 1000 iterations, seeds 0-2.
base:
  env: Swimmer-v4
  agents: 8
  algo: admm
  keep_checkpoints: 1
grid:
  fraction: [1.0, 0.75, 0.5]
budgets:
  paper: {iterations: 1000, seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]}
  cpu: {iterations: 150, seeds: [0, 1, 2]}
  horizon:
    iterations: 1000
    seeds: [0, 1, 2]
    grid: {fraction: [1.0, 0.75, 0.5]}
paper:
  source: Figure 4; no table
  claim: With 75% and 50% of the agents per round the final rewards drop by less than 6%.
