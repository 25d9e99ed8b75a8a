#!/usr/bin/env bash
# The main job: a small real ROS 2 federation (server + 4 agent processes, FedNPG-ADMM on
# Swimmer-v4) with all traffic recorded to a rosbag2 MCAP bag, then the bandwidth audit, the replay
# check and the plots. Sets up .venv if needed. Extra arguments go to `fednpg run`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source "${FEDNPG_VENV:-.venv}/bin/activate"
out=${OUT:-runs/demo}
rm -rf "$out"
fednpg run --env Swimmer-v4 --agents 4 --algo admm --iterations 10 --record --out "$out" "$@"
fednpg audit "$out/traffic"
fednpg replay "$out/traffic"
fednpg plot "$out"
