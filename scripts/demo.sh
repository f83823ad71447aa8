#!/usr/bin/env bash
# The main job: a whole simulated ADIS lab on this machine, no hardware (`adis demo`):
# two simulated AR.Drone 2.0 drones, four synthetic ceiling cameras with overlaps, the
# localization server, one onboard firmware (adis-fw's runtime) per drone flying an example
# controller (hover, figure-8), and the dashboard in your browser.
#
# On a terminal it runs until Ctrl-C: open the URL it prints, watch the floor map and the
# telemetry, take off, land, start controllers, click the map to move a set-point. Elsewhere
# (CI, a pipe) it runs headless for ADIS_DEMO_SECONDS (30) and exits 0 only if every drone met
# its flight goal. Extra arguments go to `adis demo` (see `adis demo --help`).
set -euo pipefail
cd "$(dirname "$0")/.."
command -v cargo >/dev/null || { echo "cargo not found: install rustup first (https://rustup.rs)"; exit 1; }
bash scripts/setup.sh --demo
echo "== building adis (release)"
cargo build --release --locked -q -p adis --bin adis
adis="${CARGO_TARGET_DIR:-target}/release/adis"
if [[ -t 1 && -z "${CI:-}" ]]; then
  exec "$adis" demo "$@"
else
  exec "$adis" demo --headless --duration "${ADIS_DEMO_SECONDS:-30}" "$@"
fi
