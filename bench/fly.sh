#!/usr/bin/env bash
# Onboard vs host control, side by side in one run: adis-fw next to the drone (its tick locked
# to the fixes with the early run, the lock waiting for its slot, a fixed grid; the fixes from the
# camera directly or over lab Wi-Fi), and adis fly over lab Wi-Fi (10-20 ms, 5 % loss each way)
# and over bad Wi-Fi (FLY_DELAY_MS + FLY_JITTER_MS each way, FLY_LOSS each way; default
# 20-40 ms, 20 %), each flying a simulated drone in real time; prints the hover and figure-8
# errors and the fix-to-command latency (40 probes, and the firmware's own count) as a table.
# Environment: HOVER_S (30), PROBES (40), FIGURE8_S (24), FLY_DELAY_MS, FLY_JITTER_MS, FLY_LOSS.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --locked -q -p adis-controllers --bin adis-fw -p adis --bin adis
cargo bench --locked -q -p adis-tests --bench fly
