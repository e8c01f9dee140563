#!/usr/bin/env bash
# Copies a sweep's small per-run files into a results folder of the repository:
# config.json, progress.csv, test_returns.csv and status.json of every run, in the sweep's
# own layout (teachers/..., students/...), so that `dcur report DEST` rebuilds its tables.
# Never bags, policies, checkpoints or logs. Paths under SWEEP_OUT in config.json are written
# relative to SWEEP_OUT (teachers/hopper_td3/bag), so that no path of this machine is published
# and a student still names its teacher's bag as the teacher's config.json does.
# With UNDER (say students/table1_rest), only the runs below SWEEP_OUT/UNDER.
#   scripts/publish_results.sh "$RUNS/hopper-paper-scale" docs/results/hopper-paper-scale/runs
set -euo pipefail
if [[ $# -lt 2 || $# -gt 3 || ! -d "$1" ]]; then
  echo "usage: $0 SWEEP_OUT DEST [UNDER] (SWEEP_OUT must be a directory)" >&2
  exit 2
fi
src="$(cd "$1" && pwd)"
dest="$2"
roots=("$src/teachers" "$src/students")
if [[ $# -eq 3 ]]; then
  if [[ ! -d "$src/$3" ]]; then
    echo "$0: no directory $src/$3" >&2
    exit 2
  fi
  roots=("$src/$3")
fi
# "SWEEP_OUT/x" -> "x" and "SWEEP_OUT" -> "." in every JSON string of one config.json.
relative_paths() {
  python3 - "$1" "$2" <<'PY'
import json, sys
root, path = sys.argv[1].rstrip("/"), sys.argv[2]
def strip(value):
    if isinstance(value, str):
        return "." if value == root else value[len(root) + 1:] if value.startswith(root + "/") else value
    if isinstance(value, dict):
        return {key: strip(item) for key, item in value.items()}
    if isinstance(value, list):
        return [strip(item) for item in value]
    return value
with open(path) as handle:
    config = json.load(handle)
with open(path, "w") as handle:
    handle.write(json.dumps(strip(config), indent=2) + "\n")
PY
}

count=0
while IFS= read -r -d '' config; do
  run_dir="$(dirname "$config")"
  relative="${run_dir#"$src"/}"
  mkdir -p "$dest/$relative"
  for name in config.json progress.csv test_returns.csv status.json; do
    if [[ -f "$run_dir/$name" ]]; then cp "$run_dir/$name" "$dest/$relative/$name"; fi
  done
  relative_paths "$src" "$dest/$relative/config.json"
  count=$((count + 1))
done < <(find "${roots[@]}" -name config.json -not -path '*/checkpoint*' -print0 2>/dev/null)
echo "published the small files of $count run(s) to $dest"
