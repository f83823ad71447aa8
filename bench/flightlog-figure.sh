#!/usr/bin/env bash
# A recorded flight for docs/flight-logs.md: `adis sim` (one drone, mocap fixes), the real
# `adis-fw` flying the figure-8 example controller on those fixes, and `adis record` taking the
# drone's telemetry and a copy of the fixes; then `adis plot` draws the log into
# docs/img/flightlog-*.png. Addresses 127.0.9.1-3 (loopback aliases), standard ports. About 40 s. Usage: [LOG_OUT=FILE] bash bench/flightlog-figure.sh [SECONDS_OF_FIGURE8]
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-25}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-target}
cargo build --release --locked -q -p adis --bin adis
cargo build --release --locked -q -p adis-controllers --bin adis-fw
bin=$CARGO_TARGET_DIR/release
work=$(mktemp -d)
pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; rm -rf "$work"; }
trap cleanup EXIT
key=$(printf '4d%.0s' $(seq 32))
echo "$key" > "$work/lab.key"
cat > "$work/fw.toml" <<TOML
drone_id = 7
marker_ids = [1]
[drone]
address = "127.0.9.1"
[link]
key_file = "lab.key"
fixes_listen = "127.0.9.2:5570"
commands_listen = "127.0.9.2:5572"
telemetry_to = ["127.0.9.3:5571"]
[console]
listen = "127.0.9.2:2323"
TOML
"$bin/adis" record --listen 127.0.9.3:5571 --listen 127.0.9.3:5575 --key "$work/lab.key" \
  --out "$work/flight.mcap" --status-every 0 2> "$work/record.log" & pids+=($!)
"$bin/adis" sim --ip 127.0.9.1 --status-every 0 --mocap-to 127.0.9.2:5570 --mocap-to 127.0.9.3:5575 \
  --mocap-key "$work/lab.key" 2> "$work/sim.log" & pids+=($!)
sleep 0.5
(cd "$work" && exec "$bin/adis-fw" --config fw.toml > fw.out 2> fw.log) & pids+=($!)
sleep 1.5
exec 3<>/dev/tcp/127.0.9.2/2323
# The console's login: its greeting's second line is the challenge, answered from the lab key.
read -r -t 5 _banner <&3; read -r -t 5 challenge <&3
nonce=$(sed -n 's/^challenge: drone [0-9]* nonce \([0-9a-f]*\).*/\1/p' <<<"$challenge")
answer=$("$bin/adis" console --answer "$nonce" --drone 7 --key "$work/lab.key")
printf 'auth %s\ngoto 0 0 1\nstart figure8\ntakeoff\n' "$answer" >&3
sleep "$secs"
printf 'land\n' >&3
sleep 4
exec 3>&-
kill -TERM "${pids[0]}"; wait "${pids[0]}" || true
cat "$work/record.log"; tail -n 3 "$work/sim.log" "$work/fw.log"
"$bin/adis" plot "$work/flight.mcap" --out "$work/plots"
if [[ -n ${LOG_OUT:-} ]]; then cp "$work/flight.mcap" "$LOG_OUT"; echo "kept the log as $LOG_OUT"; fi
for f in trajectories fix_rate tracking_error; do cp "$work/plots/$f.png" "docs/img/flightlog-$f.png"; done
echo "wrote docs/img/flightlog-{trajectories,fix_rate,tracking_error}.png"
