#!/usr/bin/env bash
# Run coopmerge's fuzz targets (issue 34) with cargo-fuzz and libFuzzer for a chosen time each.
#
#   scripts/fuzz.sh [SECONDS] [TARGET...]     default: 600 s for every target, two at a time
#
# Needs a nightly toolchain and cargo-fuzz (`rustup toolchain install nightly`, `cargo install
# cargo-fuzz`). Each target starts from its corpus in fuzz/corpus/TARGET and adds what it finds
# there; a crash lands in fuzz/artifacts/TARGET/ (copy it to fuzz/regressions/TARGET/ with a
# name saying what it pins, then fix it: tests/fuzz_corpora_replay.rs replays both folders in
# .ci/run). Inputs may ask for at most 1 GiB (COOPMERGE_MAX_MEMORY), under libFuzzer's 2 GiB
# RSS limit. The log of each target, with its executions per second, goes to
# fuzz/logs/TARGET.log; `scripts/fuzz.sh` prints each target's totals at the end.
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
secs=${1:-600}
shift || true
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
  targets=(scene_json scenario_toml run_config checkpoint policy_file env_args)
fi
jobs=${FUZZ_PARALLEL:-2}
export COOPMERGE_MAX_MEMORY=1073741824
cargo +nightly fuzz build -O
mkdir -p logs
run_one() {
  local t=$1
  mkdir -p "corpus/$t"
  cargo +nightly fuzz run -O "$t" "corpus/$t" -- \
    -max_total_time="$secs" -timeout=20 -rss_limit_mb=2048 -max_len=$([ "$t" = policy_file ] && echo 65536 || echo 4096) -print_final_stats=1 \
    >"logs/$t.log" 2>&1 && echo "$t: clean" || echo "$t: FAILED (see fuzz/logs/$t.log and fuzz/artifacts/$t/)"
}
export -f run_one
export secs
printf '%s\n' "${targets[@]}" | xargs -P "$jobs" -I{} bash -c 'run_one {}'
for t in "${targets[@]}"; do
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "logs/$t.log" | grep -o '[0-9]*$' || echo '?')
  rate=$(grep -o 'exec/s: [0-9]*' "logs/$t.log" | tail -1 | grep -o '[0-9]*$' || echo '?')
  echo "$t: $execs executions in ${secs} s (last reported $rate exec/s), corpus $(ls "corpus/$t" | wc -l) inputs"
done
