#!/usr/bin/env bash
# Create .venv at the repository root and install bobmimic with its test tools and the ONNX
# exporter and runtime (idempotent).
set -euo pipefail
cd "$(dirname "$0")"
PYTHON=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
# The CPU build of torch (DESIGN section 9): pinned first so nothing pulls a CUDA build.
.venv/bin/pip install -q --disable-pip-version-check torch==2.13.0
.venv/bin/pip install -q --disable-pip-version-check -e '.[dev,onnx]'
