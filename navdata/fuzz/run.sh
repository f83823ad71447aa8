#!/usr/bin/env bash
# Runs every navdata fuzz target for SECONDS (default 600) one after the other and prints the
# libFuzzer statistics (executions, coverage) of each: the figures in docs/fuzzing.md.
# Needs a nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`).
set -euo pipefail
cd "$(dirname "$0")"
secs=${1:-600}
targets=${TARGETS:-navdata_parse navdata_roundtrip at_parse at_roundtrip}
mkdir -p logs
cargo +nightly fuzz build -O >/dev/null
for t in $targets; do
  case $t in navdata*) seeds=seeds/navdata ;; link*) seeds=seeds/link ;; pave*) seeds=seeds/pave ;; *) seeds=seeds/at ;; esac
  mkdir -p "corpus/$t"
  echo "== $t: ${secs}s"
  cargo +nightly fuzz run -O "$t" "corpus/$t" "$seeds" -- \
    -max_total_time="$secs" -print_final_stats=1 -max_len=4096 >"logs/$t.log" 2>&1 || {
      echo "$t FAILED: see navdata/fuzz/logs/$t.log and navdata/fuzz/artifacts/$t/"; exit 1; }
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "logs/$t.log" | grep -o '[0-9]*$')
  cov=$(grep -o 'cov: [0-9]*' "logs/$t.log" | tail -1 | grep -o '[0-9]*')
  echo "$t: ${execs} executions in ${secs}s, ${cov} coverage points, no crash"
done
