#!/usr/bin/env bash
# The longer Swimmer-v4 comparison of docs/benchmarks.md: FedNPG-ADMM vs exact FedNPG
# (distributed CG) vs FedPPO, N=8 agents, T=2048, seed 0, two runs at a time.
#   bash scripts/compare_swimmer.sh [ITERATIONS] [OUTDIR]
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source "${FEDNPG_VENV:-.venv}/bin/activate"
iters=${1:-200}
out=${2:-runs/compare_swimmer}
mkdir -p "$out"
for algo in admm fednpg-cg fedppo; do
  echo "fednpg simulate --env Swimmer-v4 --agents 8 --algo $algo --iterations $iters --seed 0 --out $out/$algo --quiet"
done | xargs -P 2 -I{} sh -c '{}'
fednpg plot "$out"/admm "$out"/fednpg-cg "$out"/fedppo --out "$out/plots"
