#!/usr/bin/env bash
# Create .venv at the repository root and install bobmimic with its test tools, the ONNX
# exporter and runtime, and stable-baselines3 for `bench sb3` (idempotent).
#
# TORCH_INDEX_URL: the package index to take torch from. This machine's pip finds the CPU build
# by itself (DESIGN section 9); where the default index serves the CUDA build (several GB), use
# TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu ./setup.sh
set -euo pipefail
cd "$(dirname "$0")"
PYTHON=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
echo "setup.sh: installing torch 2.13.0 and bobmimic into .venv (minutes the first time)" >&2
# torch first and pinned, so that nothing else pulls another build of it.
.venv/bin/pip install -q --disable-pip-version-check ${TORCH_INDEX_URL:+--index-url "$TORCH_INDEX_URL"} torch==2.13.0
# the rest at the versions the recorded trajectories were made with (constraints.txt)
.venv/bin/pip install -q --disable-pip-version-check -c constraints.txt -e '.[dev,onnx,bench]'
