#!/usr/bin/env bash
# The main job: the most complete ADIS run that exists on one machine with no hardware.
# Today: two simulated AR.Drone 2.0 drones (`adis sim`); a third-party client (npm ar-drone)
# takes off, flies and lands drone 0 while `adis navdata capture` performs the real navdata
# handshake with drone 1 and decodes what it records; then the real captures shipped with the
# project are decoded. (The full simulated lab with cameras and onboard controllers, `adis demo`,
# replaces this as it lands.)
set -euo pipefail
cd "$(dirname "$0")/.."
command -v cargo >/dev/null || { echo "cargo not found: install rustup first (https://rustup.rs)"; exit 1; }
bash scripts/setup.sh
echo "== building adis (release)"
cargo build --release --locked -q -p host-sdk --bin adis
adis=./target/release/adis
work=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$work"' EXIT

echo
echo "== adis sim: two drones on 127.0.0.1 and 127.0.0.2 (the standard ports of a real drone)"
$adis sim --drones 2 --status-every 0 2> "$work/sim.log" &
sleep 0.5
head -n 3 "$work/sim.log"

echo
echo "== npm ar-drone (node-ar-drone) flies drone 0: take-off, forward, spin, up, land (about 17 s)"
node tests/clients/node-ar-drone-flight.js 127.0.0.1 > "$work/node.json" &
node_pid=$!
echo "== meanwhile adis navdata capture records full 200 Hz navdata from drone 1"
$adis navdata capture --drone 127.0.0.2 --full --count 400 --out "$work/drone1.adisnav"
$adis navdata decode --json "$work/drone1.adisnav" | tail -n 1 > "$work/last.json"
python3 - "$work/last.json" <<'PY'
import json, sys
p = json.load(open(sys.argv[1]))
d = p["options"]["demo"]
print(f"   last packet: seq {p['sequence']}, {p['size']} bytes, {len(p['options'])} options, "
      f"{d['ctrl_state_name']}, battery {d['battery_percent']} %, ultrasound "
      f"{p['options']['raw_measures']['alt_temp_raw_mm']} mm")
PY
wait $node_pid
python3 - "$work/node.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
print(f"   the client saw {s['packets']} navdata packets, control states {' -> '.join(s['states'])}")
print(f"   altitude in flight {s['minFlyingAltitude']:.2f} to {s['maxAltitude']:.2f} m, battery {s['battery']} %, errors: {s['errors'] or 'none'}")
PY
echo
echo "== what the simulator logged"
kill %1 2>/dev/null || true
sleep 0.3
grep -v "^drone [01]: navdata udp" "$work/sim.log" | head -n 30

echo
echo "== a real full navdata packet captured from a drone (fw 2.x), decoded (first lines)"
$adis navdata decode navdata/tests/fixtures/navdata-full-fw2.bin | head -n 25
echo "   ... every field of every option: $adis navdata decode navdata/tests/fixtures/navdata-full-fw2.bin"
