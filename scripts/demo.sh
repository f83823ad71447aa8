#!/usr/bin/env bash
# The main job: the most complete ADIS run that exists on one machine with no hardware.
# Today: build the `adis` tool and decode the real drone captures shipped with the project,
# as a table and as JSON. (The full simulated lab, `adis demo`, replaces this as it lands.)
set -euo pipefail
cd "$(dirname "$0")/.."
command -v cargo >/dev/null || { echo "cargo not found: install rustup first (https://rustup.rs)"; exit 1; }
echo "== building adis (release)"
cargo build --release --locked -p host-sdk --bin adis
adis=./target/release/adis
fx=navdata/tests/fixtures
echo
echo "== a real full navdata packet (200 Hz mode, 28 options), decoded"
$adis navdata decode "$fx/navdata-full-fw2.bin" | head -n 60
echo "   ... (every field of every option: run '$adis navdata decode $fx/navdata-full-fw2.bin')"
echo
echo "== the bootstrap packet a drone sends before it is configured, as JSON"
$adis navdata decode --json "$fx/navdata-bootstrap.bin"
echo
echo "== a damaged packet is refused with the reason"
tmp=$(mktemp); trap 'rm -f "$tmp"' EXIT
python3 - "$fx/navdata-full-fw2.bin" "$tmp" <<'PY'
import sys
b = bytearray(open(sys.argv[1], 'rb').read()); b[100] ^= 0xFF
open(sys.argv[2], 'wb').write(b)
PY
$adis navdata decode "$tmp" || echo "(exit status $?, as expected)"
