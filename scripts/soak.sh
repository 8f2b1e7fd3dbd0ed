#!/usr/bin/env bash
# Soak test (issue 7): a real multi-process team, tolerant of faults, under injected
# loss, delay, duplication and reordering of increment blocks and with a robot killed
# (SIGKILL) and restarted every few seconds, for a set time. Writes out/soak/report.txt
# (the world's report and the launcher's kill log) and out/soak/soak.json, and exits
# non-zero if after repair any robot's belief differs from the centralized posterior,
# a ledger differs from the world's data log, or a belief was improper.
#
#   scripts/soak.sh                   # 30 minutes, 4 robots, 20% loss, 2-round delays, 10% duplicates, kill every 30 s
#   scripts/soak.sh --minutes 1       # any `fedaif soak` option overrides the defaults
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TERM_COLOR=never
out=out/soak
mkdir -p "$out"
cargo build --release --quiet
# The soak's own copy of the binary: restarted robots run exactly what the run began with,
# even if the tree is rebuilt meanwhile.
bin="$out/fedaif"
cp target/release/fedaif "$bin"
defaults=(--robots 4 --seed 7 --minutes 30 --drop 0.2 --delay 2 --dup 0.1 --reorder --kill-every 30)
status=0
"$bin" soak "${defaults[@]}" "$@" --json "$out/soak.json" >"$out/report.txt" 2>"$out/stderr.txt" || status=$?
cat "$out/report.txt"
grep -c "killed robot" "$out/stderr.txt" | xargs printf "kills logged: %s\n"
rm -f "$bin"
exit $status
