#!/usr/bin/env bash
# The suite runs behind the README's "Robust avoidance" table and docs/suites/.
# Seed 1 is the tuning suite, seed 2 the held-out one, seeds 3 and 4 further held-out
# draws (drawn after the preset was fixed). The preset's gain is 160 1/s (deviation 33);
# the runs at gamma = 40 are the preset until that release. About 5 h on 2 cores.
# Usage: bash benchmarks/robust_suite.sh [OUT]   (default: suite-results)
set -euo pipefail
out=${1:-suite-results}
mkdir -p "$out"
gen() { wholearm suite generate --no-progress --jobs 2 "$@"; }
run() { wholearm suite run --no-progress --jobs 2 "$@"; }
gf=controller.gradient_flow
gen --seed 1 --count 200 --out "$out/suite-seed1"
gen --seed 2 --count 68 --out "$out/suite-seed2"
gen --seed 2 --count 200 --out "$out/suite-seed2-200"
gen --seed 1 --count 40 --speed 2 --out "$out/suite-seed1-x2"
gen --seed 3 --count 200 --out "$out/suite-seed3"
gen --seed 4 --count 200 --out "$out/suite-seed4"
run "$out/suite-seed1" --method gradient-flow --out "$out/s1-rec"
run "$out/suite-seed1" --method gradient-flow --set "$gf.self_motion_drive=\"flow\"" --out "$out/s1-pull"
run "$out/suite-seed1" --method gradient-flow --set "$gf.preset=\"gradient\"" --out "$out/s1-gradient"
run "$out/suite-seed1" --method potential-field --out "$out/s1-pf"
run "$out/suite-seed1" --method gradient-flow --set "$gf.gamma=10.0" --out "$out/s1-g10"
run "$out/suite-seed1" --method gradient-flow --set "$gf.gamma=40.0" --out "$out/s1-g40"
run "$out/suite-seed1" --method gradient-flow --set "$gf.gamma=640.0" --out "$out/s1-g640"
run "$out/suite-seed2" --method gradient-flow --out "$out/s2-rec"
run "$out/suite-seed2" --method gradient-flow --set "$gf.self_motion_drive=\"flow\"" --out "$out/s2-pull"
run "$out/suite-seed2" --method potential-field --out "$out/s2-pf"
run "$out/suite-seed2-200" --method gradient-flow --out "$out/s2-200-rec"
run "$out/suite-seed2-200" --method gradient-flow --set "$gf.gamma=40.0" --out "$out/s2-200-g40"
run "$out/suite-seed2-200" --method gradient-flow --set "$gf.gamma=10.0" --out "$out/s2-200-g10"
run "$out/suite-seed2-200" --method gradient-flow --set "$gf.gamma=640.0" --out "$out/s2-200-g640"
run "$out/suite-seed1-x2" --method gradient-flow --out "$out/s1x2-rec"
run "$out/suite-seed1-x2" --method gradient-flow --set "$gf.gamma=40.0" --out "$out/s1x2-g40"
run "$out/suite-seed3" --method gradient-flow --out "$out/s3-rec"
run "$out/suite-seed3" --method gradient-flow --set "$gf.gamma=40.0" --out "$out/s3-g40"
run "$out/suite-seed3" --method gradient-flow --set "$gf.gamma=640.0" --out "$out/s3-g640"
run "$out/suite-seed3" --method potential-field --out "$out/s3-pf"
run "$out/suite-seed4" --method gradient-flow --out "$out/s4-rec"
run "$out/suite-seed4" --method potential-field --out "$out/s4-pf"
run "$out/suite-seed4" --method gradient-flow --set "$gf.gamma=10.0" --out "$out/s4-g10"
run "$out/suite-seed4" --method gradient-flow --set "$gf.gamma=40.0" --out "$out/s4-g40"
run "$out/suite-seed4" --method gradient-flow --set "$gf.gamma=640.0" --out "$out/s4-g640"
grep -h '^\*\*Success' "$out"/*/suite.md
python benchmarks/causal_oracle.py "$out/suite-seed1" --runs "$out/s1-rec" "$out/s1-pull" "$out/s1-pf"
python benchmarks/causal_oracle.py "$out/suite-seed2" --runs "$out/s2-rec" "$out/s2-pull" "$out/s2-pf"
python benchmarks/causal_oracle.py "$out/suite-seed3" --runs "$out/s3-rec" "$out/s3-g40" "$out/s3-g640" "$out/s3-pf"
