name: fig3_humanoid
description: >-
  Figure 3 (right), Humanoid-v4, N = 8: FedPPO vs standard FedNPG vs FedNPG-ADMM, rewards and
  per-agent uplink (log scale). d = 727,074 (512x512x512 MLP), T = 512, rho = 0.01, as in the
  paper; the critic's learning rate is 1e-3, as on the other tasks (sb3-contrib TRPO's: the
  paper's table says 1e-5, its text that it follows SB3; docs/algorithm.md). "FedNPG" is distributed CG with 10 iterations (TRPO's
  count, not run to tolerance: one agent-round costs about 1.3 s on one core); the
  explicit H_i would be 4.2 TB per agent per round. cpu budget cuts, hard: 10 iterations
  instead of 3000 and seed 0 only, so the reward curves show the start of training and
  nothing about final rewards; the uplink per agent per round is exact at any length.
  horizon budget cuts: 300 iterations instead of 3000, seed 0 only (measured on two agent
  workers: 51 min of wall time each for ADMM and FedNPG, 70 min for FedPPO, 2:52 for the three;
  34-46 min of core time per 100 iterations), enough to show
  learning (1.2M steps), not final rewards. A run's resume point is 354 MB, too large to
  commit (stage_results.py holds it back), so each must end within the session it starts in:
  run them at a session's start with --jobs 1.
base:
  env: Humanoid-v4
  agents: 8
  keep_checkpoints: 1
grid:
  algo: [admm, fednpg-cg, fedppo]
budgets:
  paper: {iterations: 3000, seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]}
  cpu: {iterations: 10, seeds: [0]}
  horizon:
    iterations: 300
    seeds: [0]
paper:
  source: Figure 3 (b), (d); no table
  claim: >-
    FedNPG methods beat FedPPO; ADMM slightly below FedNPG on Humanoid; ADMM cuts the uplink
    by about 6 orders of magnitude against FedNPG.
