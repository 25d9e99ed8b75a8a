name: fig3_swimmer
description: >-
  Figure 3 (left), Swimmer-v4, N = 8: FedPPO vs standard FedNPG vs FedNPG-ADMM, rewards and
  per-agent uplink (log scale). "FedNPG" is the exact direction by distributed CG (fednpg-cg,
  CG to tolerance, as in table2_swimmer), so its measured uplink is (1 + CG iterations) x d
  float64 per round, not the (d + d^2) x 8 = 189.6 MB of the explicit-Hessian FedNPG whose
  curve the paper shows (that figure is the theory line in docs/results_cpu_wave1.md). The admm and
  fednpg-cg runs are the very runs of table2_swimmer at N = 8 (same settings, run once).
  cpu budget cuts: 150 iterations instead of 1000, seeds 0-2 instead of 0-9.
  horizon budget: the paper's 1000 iterations, seeds 0-2; FedNPG there is fednpg-cg at 10 CG
  iterations (TRPO's count, as sb3-contrib and our single-agent benchmark), not run to
  tolerance.
base:
  env: Swimmer-v4
  agents: 8
  keep_checkpoints: 1
grid:
  - {algo: [admm, fedppo]}
  - {algo: [fednpg-cg], cg_iters: [100]}
budgets:
  paper: {iterations: 1000, seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]}
  cpu: {iterations: 150, seeds: [0, 1, 2]}
  horizon:
    iterations: 1000
    seeds: [0, 1, 2]
    grid: {algo: [admm, fednpg-cg, fedppo]}
paper:
  source: Figure 3 (a), (c); no table
  claim: >-
    FedNPG methods beat FedPPO (faster, higher final reward); ADMM slightly above FedNPG on
    Swimmer; ADMM's uplink is that of a first-order method, about 4 orders of magnitude
    below FedNPG's.
