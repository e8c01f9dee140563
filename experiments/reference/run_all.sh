#!/usr/bin/env bash
# The reference runs of the Hopper page, one after another; rerunning the same command resumes
# each from its checkpoint and skips those done.
#   experiments/reference/run_all.sh SWEEP_OUT [SEED ...]       (default seeds: 90 91 92)
# SWEEP_OUT is the paper-scale sweep's output folder: its teacher's bag is exported once to
# SWEEP_OUT/reference-buffer, and the runs go to SWEEP_OUT/students/reference/, beside dcur's own.
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
if [[ $# -lt 1 || ! -d "$1/teachers/hopper_td3/bag" ]]; then
  echo "usage: $0 SWEEP_OUT [SEED ...] (SWEEP_OUT/teachers/hopper_td3/bag must exist)" >&2
  exit 2
fi
sweep="$(cd "$1" && pwd)"
shift
seeds=("$@")
[[ ${#seeds[@]} -gt 0 ]] || seeds=(90 91 92)
if [[ -f "$sweep/teachers/hopper_td3/status.json" ]] && ! grep -q '"done"' "$sweep/teachers/hopper_td3/status.json"; then
  echo "$0: the teacher is not done yet" >&2
  exit 2
fi
buffers="$sweep/reference-buffer"
if ! compgen -G "$buffers/*/buffer/final_buffer-*.p" > /dev/null; then
  "$ROOT/.venv/bin/python" "$HERE/export_buffer.py" "$sweep/teachers/hopper_td3/bag" --out "$buffers"
fi
buffer="$(compgen -G "$buffers/*/buffer/final_buffer-*.p" | head -1)"
for curriculum in all scale:c=1.1; do
  for seed in "${seeds[@]}"; do
    name="hopper_td3-reference-$(echo "$curriculum" | tr -d ':=,')-s$seed"
    "$HERE/.venv/bin/python" "$HERE/run_reference.py" --buffer "$buffer" --curriculum "$curriculum" \
      --seed "$seed" --out "$sweep/students/reference/$name"
  done
done
