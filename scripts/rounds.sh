#!/usr/bin/env bash
# Alternating wall-clock rounds of `coopmerge bench env` for one or more binaries, the way
# docs/benchmarks.md measures since 2026-12-17: each run writes its JSON to a file, and nothing
# parses it until every round has ended (a `python3` piped beside a run took a vCPU from it and
# cost two threads about a tenth). The binaries take turns, in reverse order every other round
# (A B, then B A): two runs of one binary back to back differed by up to 15 %, with stretches
# of rounds where the first or the second run of each pair was the faster, and a fixed order
# would hand such a drift to one binary. Prints the median and best rate of each binary and
# thread count, the median thread utilisation, the rates of every round in order, and the
# median over rounds of each binary's rate divided by the first binary's in the same round
# (the VM's speed moves far more between rounds than within one).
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
    order=$(seq $#)
    [ $((r % 2)) -eq 0 ] && order=$(seq $# -1 1)
    for i in $order; do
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
    per_bin = []
    for i, b in enumerate(bins, 1):
        runs = [json.loads(l) for l in open(f"{out}/{i}-{t}.json")]
        rates = [r["env_steps_per_s"] / 1e6 for r in runs]
        per_bin.append(rates)
        util = [r["thread_utilisation"] for r in runs if r.get("thread_utilisation") is not None]
        extra = f", utilisation {statistics.median(util):.3f}" if util else ""
        print(f"{t} thread(s) {b}: median {statistics.median(rates):.2f} M, best {max(rates):.2f} M{extra}")
        print("   " + " ".join(f"{x:.2f}" for x in rates))
    for b, rates in zip(bins[1:], per_bin[1:]):
        ratio = statistics.median(o / f for o, f in zip(rates, per_bin[0]))
        print(f"{t} thread(s) {b} / {bins[0]}: median ratio per round {ratio:.3f}")
PY
