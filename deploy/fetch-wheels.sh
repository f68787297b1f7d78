#!/usr/bin/env bash
# Fill deploy/.cache/wheels with every wheel the image installs, pinned to the versions in the
# repository's .venv (the versions the tests ran with). The image build then needs no network:
# no registry is reachable here, download.pytorch.org does not resolve, and PyPI's plain `torch`
# would be a multi-GB CUDA build, while the CPU wheel lies on this machine's disk (pip finds it).
# Idempotent: a stamp of (pyproject dependencies, .venv pins) skips the work when nothing changed.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
TORCH_VERSION=${TORCH_VERSION:-2.13.0}
DIR=deploy/.cache/wheels

deps=$("$PY" -c 'import tomllib; print("\n".join(tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]))')
pins=$("$PY" -m pip freeze --exclude-editable --disable-pip-version-check)
stamp=$(printf '%s\n%s\n' "$deps" "$pins" | sha256sum | cut -c1-16)
[ -f "$DIR/.stamp-$stamp" ] && exit 0

echo "fetch-wheels: downloading into $DIR" >&2
rm -rf "$DIR.tmp" && mkdir -p "$DIR.tmp"
printf '%s\n' "$pins" | grep -v '^-e ' > "$DIR.tmp/.pins.txt"
# setuptools: the image builds bobmimic itself offline, without build isolation.
# shellcheck disable=SC2086  # $deps is one requirement per line, none with spaces
if ! "$PY" -m pip download -q --disable-pip-version-check -d "$DIR.tmp" -c "$DIR.tmp/.pins.txt" \
    "torch==$TORCH_VERSION" "setuptools>=68" $deps >"$DIR.tmp/.log" 2>&1; then
    cat "$DIR.tmp/.log" >&2
    exit 1
fi
ls "$DIR.tmp"/torch-"$TORCH_VERSION"*.whl >/dev/null   # fail loudly if the CPU wheel is missing
touch "$DIR.tmp/.stamp-$stamp"
rm -rf "$DIR" && mv "$DIR.tmp" "$DIR"
