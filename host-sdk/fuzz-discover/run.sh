#!/usr/bin/env bash
# Runs the discovery fuzz targets for SECONDS each (default 300) and prints libFuzzer's
# statistics. Needs a nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`).
set -euo pipefail
cd "$(dirname "$0")"
secs=${1:-300}
mkdir -p logs
cargo +nightly fuzz build --fuzz-dir . -O >/dev/null
for t in ${TARGETS:-discover_arp discover_registry flightlog_read}; do
  case $t in discover_arp) seeds=seeds/arp ;; discover_registry) seeds=seeds/registry ;; *) seeds=seeds/flightlog ;; esac
  mkdir -p "corpus/$t"
  echo "== $t: ${secs}s"
  cargo +nightly fuzz run --fuzz-dir . -O "$t" "corpus/$t" "$seeds" -- \
    -max_total_time="$secs" -print_final_stats=1 -max_len="$([[ $t == flightlog_read ]] && echo 32768 || echo 4096)" >"logs/$t.log" 2>&1 || {
      echo "$t FAILED: see host-sdk/fuzz-discover/logs/$t.log and artifacts/$t/"; exit 1; }
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "logs/$t.log" | grep -o '[0-9]*$')
  cov=$(grep -o 'cov: [0-9]*' "logs/$t.log" | tail -1 | grep -o '[0-9]*')
  echo "$t: ${execs} executions in ${secs}s, ${cov} coverage points, no crash"
done
