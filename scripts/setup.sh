#!/usr/bin/env bash
# Create (or refresh) the project venv in .venv: torch CPU 2.13.0, ROS 2 Jazzy wheels, the
# project itself (editable) and the test tools. Safe to run again: it skips what is current.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
VENV=${FEDNPG_VENV:-.venv}
stamp="$VENV/.fednpg-installed"
want=$(cat pyproject.toml constraints.txt | sha256sum | cut -c1-16)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0
fi
if ! command -v "$PY" >/dev/null; then
  echo "setup: $PY not found (fednpg-ros needs Python 3.11: the ROS 2 Jazzy wheels are built for it)" >&2
  exit 1
fi
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip
# torch first and pinned: anything looser pulls a multi-GB CUDA build from PyPI.
"$VENV/bin/python" -m pip install -q -c constraints.txt "torch==2.13.0"
# constraints.txt: the numeric packages at the versions the committed runs resume under.
"$VENV/bin/python" -m pip install -q -c constraints.txt -e ".[ros,test]"
# From the repository root, `import msgs_adapter` would find the ROS package directory
# msgs_adapter/ as a namespace package before the editable finder runs. Real path entries
# for the three package directories make the regular packages win wherever you stand.
site=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
printf '%s\n' "$PWD/fednpg_agent_node" "$PWD/fednpg_server_node" "$PWD/msgs_adapter" > "$site/fednpg_ros_packages.pth"
echo "$want" > "$stamp"
echo "setup: $VENV ready" >&2
