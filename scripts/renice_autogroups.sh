#!/usr/bin/env bash
# Keeps a long run at low priority where the kernel schedules by autogroup
# (/proc/sys/kernel/sched_autogroup_enabled = 1): there each session is a group, the groups share
# the CPU equally and `nice` counts only inside one. The sweep's workers start sessions of their
# own, so this lowers the autogroup of every process whose command line matches PATTERN to 19.
#   setsid nohup scripts/renice_autogroups.sh 'hopper_paper_scale|hopper-paper-scale/' > /dev/null 2>&1 &
set -uo pipefail
if [[ $# -ne 1 ]]; then
  echo "usage: $0 PATTERN (an extended regular expression, as pgrep -f takes)" >&2
  exit 2
fi
while true; do
  for pid in $(pgrep -f "$1"); do
    echo 19 > "/proc/$pid/autogroup" 2>/dev/null
  done
  sleep 20
done
