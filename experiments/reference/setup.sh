#!/usr/bin/env bash
# Sets up the reference: the original DCUR code at its pinned commit, and a venv of its own.
#   DCUR_REPOSITORY  where to clone it from (default: GitHub); a local mirror works too
# The original's files are not committed here: this script fetches them into experiments/reference/DCUR.
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
COMMIT=1cdb00e7e68060ad3bba9a497106c327f6b5a663
REPOSITORY="${DCUR_REPOSITORY:-https://github.com/DanielTakeshi/DCUR}"
CHECKOUT="$HERE/DCUR"
VENV="$HERE/.venv"

if [[ ! -d "$CHECKOUT/.git" ]]; then
  git clone --quiet --no-checkout "$REPOSITORY" "$CHECKOUT"
fi
git -C "$CHECKOUT" -c advice.detachedHead=false checkout --quiet "$COMMIT"
echo "[reference] DCUR at $(git -C "$CHECKOUT" rev-parse --short HEAD)"

if [[ ! -x "$VENV/bin/python" ]]; then
  "${PYTHON:-python3.11}" -m venv "$VENV"
fi
# The same torch, gymnasium, MuJoCo and numpy as dcur-ros's runs, and what the original imports.
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check \
  torch==2.13.0 "gymnasium[mujoco]==1.4.0" mujoco==4.2.0 numpy==2.4.6 scipy joblib
echo "[reference] ready: $VENV"
