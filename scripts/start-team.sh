#!/usr/bin/env bash
# Start the processes of a team by hand, one terminal each:
#
#   scripts/start-team.sh world            # terminal 1: the world server
#   scripts/start-team.sh robot 0          # terminal 2
#   scripts/start-team.sh robot 1          # terminal 3
#   scripts/start-team.sh robot 2          # terminal 4
#
# Every process must get the same team settings; set them here or in the environment:
#   RUN (run identifier, default "byhand"), ROBOTS (3), EPISODES (1), SEED (1), ARM (CF-CP-exact),
#   MAP (7x8). Extra arguments after the role are passed on (e.g. --hdr-log DIR for the world).
# Ctrl-C stops a process; the others then report it silent after --phase-timeout seconds.
set -euo pipefail
cd "$(dirname "$0")/.."
role=${1:-}
shift || true
usage() {
  # The comment block at the top of this file, without its '#'.
  awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"
}
case "$role" in
  world|robot) ;;
  *) usage; exit 2 ;;
esac
bin=target/release/fedaif
[ -x "$bin" ] || cargo build --release --quiet
common=(--run "${RUN:-byhand}" --robots "${ROBOTS:-3}" --episodes "${EPISODES:-1}" --seed "${SEED:-1}"
        --arm "${ARM:-CF-CP-exact}" --map "${MAP:-7x8}" --startup-timeout 120)
case "$role" in
  world) exec "$bin" world "${common[@]}" "$@" ;;
  robot)
    id=${1:?usage: scripts/start-team.sh robot ID}
    shift
    exec "$bin" robot --id "$id" "${common[@]}" "$@" ;;
esac
