#!/usr/bin/env bash
# Kill-and-resume harness (tests/kill_resume.rs) with more kills than CI makes: every test kills
# its run with SIGKILL after seeded random delays COOPMERGE_KILLS times (default here 10), resumes
# it each time, and checks that the finished run equals an uninterrupted one byte for byte and
# that no file of the run directory was ever partial. Usage: scripts/kill-resume.sh [KILLS]
set -euo pipefail
cd "$(dirname "$0")/.."
COOPMERGE_KILLS="${1:-10}" cargo test --locked --test kill_resume -- --nocapture --test-threads 1 2>&1 \
  | grep -E "kills landed|^test |test result"
