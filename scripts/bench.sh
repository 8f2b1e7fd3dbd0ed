#!/usr/bin/env bash
# Run the benchmarks (issue 6) and write one Markdown report, out/bench/report.md:
# the machine and date, then the IPC benchmark's tables and hdrhistogram percentiles
# (cargo bench --bench ipc), then criterion's planning times (cargo bench --bench planning).
#
#   scripts/bench.sh            # full: about 2 min for ipc plus about 2 min for planning
#   scripts/bench.sh --quick    # seconds: tiny counts, a smoke test of the whole pipeline
#   scripts/bench.sh --out DIR  # write into DIR instead of out/bench, and make the
#                               # report page DIR/report.html with its figures (fedaif report)
#
# The raw logs are kept beside the report (ipc.md, ipc.log, planning.log), and the IPC
# figures as JSON (ipc.json).
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TERM_COLOR=never

quick=0
out=out/bench
page=0
while [[ $# -gt 0 ]]; do
    case "$1" in
        --quick) quick=1 ;;
        --out)
            [[ $# -ge 2 ]] || { echo "usage: $0 [--quick] [--out DIR]" >&2; exit 2; }
            out=$2
            page=1
            shift
            ;;
        *) echo "usage: $0 [--quick] [--out DIR]" >&2; exit 2 ;;
    esac
    shift
done

mkdir -p "$out"
started=$(date +%s)

ipc_args=(--report "$out/ipc.md" --json "$out/ipc.json")
planning_args=()
if [[ $quick == 1 ]]; then
    ipc_args+=(--quick)
    planning_args+=(--quick --warm-up-time 0.2 --measurement-time 0.5)
fi

echo "== cargo bench --bench ipc -- ${ipc_args[*]}"
cargo bench --bench ipc -- "${ipc_args[@]}" >"$out/ipc.log" 2>&1 || { tail -40 "$out/ipc.log" >&2; exit 1; }
echo "== cargo bench --bench planning -- ${planning_args[*]}"
cargo bench --bench planning -- "${planning_args[@]}" >"$out/planning.log" 2>&1 || {
    tail -40 "$out/planning.log" >&2
    exit 1
}
elapsed=$(($(date +%s) - started))

commit=$(git rev-parse --short HEAD 2>/dev/null || echo unknown)
if [[ -n "$(git status --porcelain 2>/dev/null)" ]]; then commit="$commit (with uncommitted changes)"; fi

OUT="$out" QUICK="$quick" ELAPSED="$elapsed" COMMIT="$commit" \
NPROC="$(nproc)" MODEL="$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')" \
KERNEL="$(uname -sr)" RUSTC="$(rustc --version)" DATE="$(date -u '+%Y-%m-%d %H:%M UTC')" \
MEM="$(awk '/MemTotal/ {printf "%.1f GiB", $2 / 1048576}' /proc/meminfo)" \
python3 - <<'EOF'
import os, re

out = os.environ["OUT"]
e = os.environ
lines = [
    "# fedaif benchmarks",
    "",
    f"- date: {e['DATE']}",
    f"- machine: {e['NPROC']} cores ({e['MODEL']}), {e['MEM']}, {e['KERNEL']}",
    f"- build: {e['RUSTC']}, commit {e['COMMIT']}",
    f"- command: `scripts/bench.sh{' --quick' if e['QUICK'] == '1' else ''}` ({e['ELAPSED']} s in all)",
    "- how to read it: `docs/benchmarks.md`",
    "",
]
with open(os.path.join(out, "ipc.md")) as f:
    ipc = f.read()
# One level down, under this report's title.
lines += [re.sub(r"^(#+) ", r"#\1 ", l) for l in ipc.rstrip().splitlines()]
lines += ["", "## Planning time per round (`cargo bench --bench planning`, criterion)", ""]
lines += ["| benchmark | low | estimate | high |", "|---|---:|---:|---:|"]
name = None
with open(os.path.join(out, "planning.log")) as f:
    for raw in f:
        l = raw.rstrip()
        m = re.match(r"^(\S.*?)\s+time:\s+\[(.+?)\]", l)
        if m:
            name = m.group(1)
        m2 = re.search(r"time:\s+\[(\S+ \S+) (\S+ \S+) (\S+ \S+)\]", l)
        if m2 and name:
            lines.append(f"| {name} | {m2.group(1)} | {m2.group(2)} | {m2.group(3)} |")
            name = None
        elif l and not l.startswith(" ") and "time:" not in l and not l.startswith(("Benchmarking", "Found", "Warning", "Gnuplot", "   ")):
            name = l.strip()
lines.append("")
with open(os.path.join(out, "report.md"), "w") as f:
    f.write("\n".join(lines) + "\n")
EOF
echo "== wrote $out/report.md"
if [[ $page == 1 ]]; then
    # run.json: what fedaif report shows as the run's settings and version.
    COMMIT="$commit" QUICK="$quick" ELAPSED="$elapsed" OUT="$out" \
    VERSION="$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -1)" python3 - <<'PY'
import json, os, time
e = os.environ
run = {
    "command": "bench",
    "argv": ["scripts/bench.sh"] + (["--quick"] if e["QUICK"] == "1" else []) + ["--out", e["OUT"]],
    "wall_clock_s": float(e["ELAPSED"]),
    "outcome": "completed",
    "version": {"package": e["VERSION"], "commit": e["COMMIT"]},
    "unix_time": int(time.time()),
}
with open(os.path.join(e["OUT"], "run.json"), "w") as f:
    json.dump(run, f, indent=2)
PY
    echo "== cargo run --release -- report $out"
    cargo run --release --quiet -- report "$out"
fi
