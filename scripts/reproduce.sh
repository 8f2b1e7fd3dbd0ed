#!/usr/bin/env bash
# Reproduce the RockSample figures of the paper (Sec. 8.1) that the README quotes.
# Writes each run's table to out/rocksample/<name>.txt and its CSV/JSON beside it.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
bin=target/release/fedaif
out=out/rocksample
mkdir -p "$out"
run() {
  local name=$1; shift
  echo "== $name: fedaif experiment rocksample $*"
  "$bin" experiment rocksample "$@" --quiet --out "$out/$name" | tee "$out/$name.txt"
}
run table1        --map 7x8 --robots 3 --trials 1000
run n2            --map 7x8 --robots 2 --trials 1000
run n5            --map 7x8 --robots 5 --trials 1000
run rs11          --map 11x11 --robots 3 --trials 1000
run misspecified  --map 7x8 --robots 3 --trials 1000 --prior-logodds -1.5
run ablate-none   --map 7x8 --robots 3 --trials 400 --arms CF-NP,CF-CP-mean,CF-CP-exact
run ablate-prag   --map 7x8 --robots 3 --trials 400 --arms CF-NP,CF-CP-mean,CF-CP-exact --ablate pragmatic
run ablate-epi    --map 7x8 --robots 3 --trials 400 --arms CF-NP,CF-CP-exact --ablate epistemic
