#!/usr/bin/env bash
# The main job: the most complete ADIS run that exists on one machine with no hardware.
# Today: two simulated AR.Drone 2.0 drones (`adis sim`). The onboard firmware `adis-fw` (host
# build) flies drone 0 with the figure-8 controller on position fixes the simulator makes the
# way a ceiling camera would (1 cm noise, 33 ms latency, 10 % loss, authenticated on the ADIS
# link), driven from its console; meanwhile a third-party client (npm ar-drone) takes off,
# flies and lands drone 1. Then a real drone capture is decoded. The full simulated lab with
# cameras and the dashboard (`adis demo`) replaces this as it lands.
set -euo pipefail
cd "$(dirname "$0")/.."
command -v cargo >/dev/null || { echo "cargo not found: install rustup first (https://rustup.rs)"; exit 1; }
bash scripts/setup.sh
echo "== building adis and adis-fw (release)"
cargo build --release --locked -q -p host-sdk --bin adis -p drone-fw --bin adis-fw
adis=./target/release/adis
fw=./target/release/adis-fw
work=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$work"' EXIT

# A fresh lab key and the firmware's configuration (program.elf = the simulated drone 0).
head -c 32 /dev/urandom | od -An -tx1 | tr -d ' \n' > "$work/lab.key"
cat > "$work/adis-fw.toml" <<TOML
drone_id = 1
marker_ids = [1]
[drone]
address = "127.0.0.1"
[link]
key_file = "lab.key"
fixes_listen = "127.0.1.1:5570"
commands_listen = "127.0.1.1:5572"
[console]
listen = "127.0.1.1:2323"
TOML

echo
echo "== adis sim: drones on 127.0.0.1 and 127.0.0.2; drone 0's marker seen by a simulated camera"
$adis sim --drones 2 --status-every 0 --mocap-to 127.0.1.1:5570 --mocap-key "$work/lab.key" 2> "$work/sim.log" &
sleep 0.5
echo "== adis-fw: the onboard firmware, console on 127.0.1.1:2323"
$fw --config "$work/adis-fw.toml" 2> "$work/fw.log" &
sleep 0.5
echo "== npm ar-drone flies drone 1 (take-off, forward, spin, up, land: about 17 s)"
node tests/clients/node-ar-drone-flight.js 127.0.0.2 > "$work/node.json" &
node_pid=$!

echo "== the firmware's console (what you would type in telnet 127.0.1.1 2323):"
python3 - <<'PY'
import socket, time
s = socket.create_connection(("127.0.1.1", 2323))
s.settimeout(0.2)
def drain():
    out = b""
    try:
        while True:
            chunk = s.recv(65536)
            if not chunk:
                break
            out += chunk
    except socket.timeout:
        pass
    text = out.replace(b"\xff\xfb\x03", b"").decode(errors="replace").replace("\r", "")
    for line in text.splitlines():
        if line.strip() and line.strip() != "adis>":
            print("   " + line.replace("adis> ", ""))
def say(cmd, wait):
    print(f"adis> {cmd}")
    s.sendall(cmd.encode() + b"\r\n")
    time.sleep(wait)
    drain()
time.sleep(0.3); drain()
say("controllers", 0.3)
say("goto 0 0 1.0", 0.2)
say("start figure8", 0.2)
say("takeoff", 6.0)
say("log", 12.5)
say("log", 0.2)
say("status", 0.3)
say("land", 4.0)
say("status", 0.3)
say("quit", 0.2)
PY
wait $node_pid
python3 - "$work/node.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
print(f"== npm ar-drone on drone 1: {s['packets']} navdata packets, control states {' -> '.join(s['states'])}")
print(f"   altitude in flight {s['minFlyingAltitude']:.2f} to {s['maxAltitude']:.2f} m, battery {s['battery']} %, errors: {s['errors'] or 'none'}")
PY
echo
echo "== what the simulator logged"
grep -v "navdata udp" "$work/sim.log" | head -n 24

echo
echo "== a real full navdata packet captured from a drone (fw 2.x), decoded (first lines)"
$adis navdata decode navdata/tests/fixtures/navdata-full-fw2.bin | head -n 16
echo "   ... every field of every option: $adis navdata decode navdata/tests/fixtures/navdata-full-fw2.bin"
