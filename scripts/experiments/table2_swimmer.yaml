name: table2_swimmer
description: >-
  Table 2 and Figure 2 (top), Swimmer-v4: standard FedNPG vs FedNPG-ADMM for N = 1, 2, 4, 8
  agents. "FedNPG" is the exact FedNPG direction by distributed CG (fednpg-cg, run to its
  1e-10 tolerance, cap 100: 30 iterations early in training; the cap binds in 39-63% of the
  rounds later on, measured on the cpu runs),
  because the explicit-Hessian fednpg ships a 190 MB H_i per agent per round and costs about
  16x an ADMM round. Everything else is the paper's: 64x64 MLP, T = 2048, rho = 0.1,
  delta = 0.01. cpu budget cuts: 150 iterations instead of 1000, seeds 0-2 instead of 0-9.
  horizon budget: N = 1, 2, 4, 8, the paper's 1000 iterations, seeds 0-2, fednpg-cg at 10 CG
  iterations (TRPO's count) instead of to tolerance, and ADMM under Algorithm 1's own step
  (step paper, no line search) at N = 1 and 8 beside the default line search.
base:
  env: Swimmer-v4
  keep_checkpoints: 1
grid:
  - {agents: [1, 2, 4, 8], algo: [admm]}
  - {agents: [1, 2, 4, 8], algo: [fednpg-cg], cg_iters: [100]}
plot_by: algo
budgets:
  paper: {iterations: 1000, seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]}
  cpu: {iterations: 150, seeds: [0, 1, 2]}
  horizon:
    iterations: 1000
    seeds: [0, 1, 2]
    grid:
      - {agents: [1, 2, 4, 8], algo: [admm, fednpg-cg]}
      - {agents: [1, 8], algo: [admm], step: [paper]}
paper:
  source: Table 2, final rewards (mean +- std over seeds 0-9, 1000 iterations)
  values:
    - {agents: 1, algo: fednpg-cg, mean: 111.9, std: 5.4}
    - {agents: 2, algo: fednpg-cg, mean: 119.5, std: 3.4}
    - {agents: 4, algo: fednpg-cg, mean: 122.1, std: 3.6}
    - {agents: 8, algo: fednpg-cg, mean: 124.8, std: 2.4}
    - {agents: 1, algo: admm, mean: 109.4, std: 5.9}
    - {agents: 2, algo: admm, mean: 123.6, std: 10.3}
    - {agents: 4, algo: admm, mean: 127.2, std: 2.2}
    - {agents: 8, algo: admm, mean: 128.5, std: 1.9}
