name: table2_hopper
description: >-
  Table 2 and Figure 2 (bottom), Hopper-v4: standard FedNPG vs FedNPG-ADMM for N = 1, 2, 4, 8
  agents. "FedNPG" is the FedNPG direction by distributed CG (fednpg-cg, tolerance 1e-10,
  cap 100 iterations; the cap binds in 91-94% of the rounds of the cpu runs): with d = 18,438 the
  explicit H_i would be 2.7 GB per agent per round, which the fednpg baseline refuses.
  Everything else is the paper's: 128x128 MLP, T = 1024, rho = 0.1, delta = 0.01. cpu budget
  cuts: 150 iterations instead of 2000 (Hopper is far from converged there), seeds 0-2
  instead of 0-9.
  horizon budget cuts: N = 1 and 8 only (N = 2 and 4 did not fit), the paper's 2000
  iterations, seeds 0-2, and fednpg-cg at 10 CG iterations (TRPO's count) instead of to
  tolerance; and N = 8 ADMM under the paper's "Output function: Tanh" (mean_output tanh). A
  400-round screen found Tanh ends the linear mean's plateau of falls on seed 0; at the horizon
  seed 1 fell below its linear twin (1,537 against 1,995), so Tanh's N = 1 and FedNPG runs were
  cut from the plan (about 4.2 core-hours) and its ADMM runs come after the linear set.
base:
  env: Hopper-v4
  keep_checkpoints: 1
grid:
  - {agents: [1, 2, 4, 8], algo: [admm]}
  - {agents: [1, 2, 4, 8], algo: [fednpg-cg], cg_iters: [100]}
plot_by: algo
budgets:
  paper: {iterations: 2000, seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]}
  cpu: {iterations: 150, seeds: [0, 1, 2]}
  horizon:
    iterations: 2000
    seeds: [0, 1, 2]
    grid:
      - {agents: [1, 8], algo: [admm, fednpg-cg]}
      - {agents: [8], algo: [admm], mean_output: [tanh]}
paper:
  source: Table 2, final rewards (mean +- std over seeds 0-9, 2000 iterations)
  values:
    - {agents: 1, algo: fednpg-cg, mean: 1644, std: 396}
    - {agents: 2, algo: fednpg-cg, mean: 2468, std: 426}
    - {agents: 4, algo: fednpg-cg, mean: 2458, std: 171}
    - {agents: 8, algo: fednpg-cg, mean: 2736, std: 158}
    - {agents: 1, algo: admm, mean: 1473, std: 383}
    - {agents: 2, algo: admm, mean: 2384, std: 371}
    - {agents: 4, algo: admm, mean: 2507, std: 230}
    - {agents: 8, algo: admm, mean: 2719, std: 173}
