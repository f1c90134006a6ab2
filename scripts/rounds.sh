#!/usr/bin/env bash
# Alternating wall-clock rounds of `coopmerge bench env` for one or more binaries, the way
# docs/benchmarks.md measures since 2026-12-17: each run writes its JSON to a file, and nothing
# parses it until every round has ended (a `python3` piped beside a run took a vCPU from it and
# cost two threads about a tenth). Prints the median and best rate of each binary and thread
# count, the median thread utilisation, and the rates of every round in order.
#
# usage: scripts/rounds.sh ROUNDS "THREADS..." BINARY...
#   e.g. scripts/rounds.sh 11 "1 2" /tmp/coopmerge-before target/release/coopmerge
#   environment: ENVS (4096), STEPS (1000), ENGINE (batch), TRAFFIC (dense)
set -euo pipefail
rounds=$1; threads=$2; shift 2
[ $# -ge 1 ] || { echo "usage: $0 ROUNDS \"THREADS...\" BINARY..." >&2; exit 1; }
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
for r in $(seq "$rounds"); do
  for t in $threads; do
    for i in $(seq $#); do
      bin=${!i}
      "$bin" bench env --engine "${ENGINE:-batch}" --envs "${ENVS:-4096}" --steps "${STEPS:-1000}" \
        --threads "$t" --traffic "${TRAFFIC:-dense}" --json >> "$out/$i-$t.json"
    done
  done
done
python3 - "$out" "$threads" "$@" <<'PY'
import json, statistics, sys
out, threads, bins = sys.argv[1], sys.argv[2].split(), sys.argv[3:]
for t in threads:
    for i, b in enumerate(bins, 1):
        runs = [json.loads(l) for l in open(f"{out}/{i}-{t}.json")]
        rates = [r["env_steps_per_s"] / 1e6 for r in runs]
        util = [r["thread_utilisation"] for r in runs if r.get("thread_utilisation") is not None]
        extra = f", utilisation {statistics.median(util):.3f}" if util else ""
        print(f"{t} thread(s) {b}: median {statistics.median(rates):.2f} M, best {max(rates):.2f} M{extra}")
        print("   " + " ".join(f"{x:.2f}" for x in rates))
PY
