#!/usr/bin/env bash
# Which setting did the paper's table come from? (issue 35; docs/results.md, "Which start
# speeds"). The whole table under the four settings (main-lane start speeds N(5, 1) or N(15, 1),
# times the IDM's two negative-gap variants), three training seeds per learned row, 3000
# evaluation episodes per run (seed 2019), then the reference's two pretrained networks under
# the same four; and a table of each setting's fit to the paper (the sum of squared z-scores of
# `coopmerge::experiment::fit`, from each run's results.json).
#
#   scripts/paper-settings.sh [OUT]      (default runs/paper-settings; about 80 minutes on 2 cores)
#
# Every run resumes: rerunning the script after an interruption finishes what is missing, and
# rerunning it after it finished only rewrites the reports.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-runs/paper-settings}"
bin="${COOPMERGE_BIN:-target/release/coopmerge}"
[ -x "$bin" ] || cargo build --release --locked
mkdir -p "$out"
common=(--seeds 3 --threads 1 --set reproduce.eval_episodes=3000 --set reproduce.gif=false)
refs=(--set 'reproduce.policies=["reference-rl", "reference-belief-rl"]')
setting() { # name, then the flags that make the setting
  local name="$1"; shift
  "$bin" reproduce "${common[@]}" "$@" --out "$out/$name" > "$out/$name.log" 2>&1
  "$bin" reproduce "${common[@]}" "${refs[@]}" "$@" --out "$out/$name-reference" \
    > "$out/$name-reference.log" 2>&1
}
# Two settings at a time: each run trains and evaluates on one thread.
(setting v5-formula --preset paper
 setting v5-brake --preset paper --set scenario.idm_negative_gap=brake) &
(setting v15-formula --preset paper-v15
 setting v15-brake --preset paper-v15 --set scenario.idm_negative_gap=brake) &
wait

python3 - "$out" <<'EOF'
import json, sys, pathlib
out = pathlib.Path(sys.argv[1])
def s(x):
    return f"{x['sum_z2']:.1f} (p = {x['p_value']:.2g})"
print("| setting | planners (12) | learned (9) | total (21) | reference networks (6) |")
print("|---|---|---|---|---|")
for name in ["v5-formula", "v15-formula", "v5-brake", "v15-brake"]:
    fit = json.loads((out / name / "results.json").read_text())["fit"]
    ref = json.loads((out / f"{name}-reference" / "results.json").read_text())["fit"]
    print(f"| {name} | {s(fit['planners'])} | {s(fit['learned'])} | {s(fit['total'])} | {s(ref['reference'])} |")
EOF
