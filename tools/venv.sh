#!/bin/sh
# Create (or reuse) the project's virtual environment .venv and install terrajax into it,
# editable, with the extras named as arguments (e.g. `sh tools/venv.sh test`).
#
# Works where the system pip refuses to install (PEP 668, every current Debian and Ubuntu):
# nothing is installed outside .venv. Where the venv module has no ensurepip (Debian without
# python3-venv), the environment is made without pip and the system pip installs into it.
set -eu
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
    if ! "$PYTHON" -m venv .venv 2>/dev/null; then
        rm -rf .venv
        "$PYTHON" -m venv --without-pip .venv
    fi
fi
extras=""
if [ "$#" -gt 0 ]; then
    extras="[$(echo "$*" | tr ' ' ',')]"
fi
if [ -x .venv/bin/pip ]; then
    .venv/bin/python -m pip install -q --upgrade pip
    .venv/bin/python -m pip install -q -e ".$extras"
else
    "$PYTHON" -m pip --python .venv/bin/python install -q -e ".$extras"
fi
