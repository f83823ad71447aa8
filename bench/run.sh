#!/usr/bin/env bash
# Reproduces the navdata figures of docs/benchmarks.md in one run: ADIS's navdata crate
# (criterion) and npm ar-drone's parseNavdata (node) on the same packet bytes, same machine,
# printed side by side and written to target/bench-navdata.md.
#
#   bash bench/run.sh            # the figures docs/benchmarks.md quotes
#   bash bench/run.sh --quick    # shorter criterion and node measurements, for a smoke test
set -euo pipefail

usage() {
    sed -n '2,7s/^# \{0,1\}//p' "${BASH_SOURCE[0]}"
}

quick=0
for arg in "$@"; do
    case "$arg" in
        --quick) quick=1 ;;
        -h | --help) usage; exit 0 ;;
        *) echo "run.sh: unknown argument: $arg" >&2; usage >&2; exit 2 ;;
    esac
done

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

for tool in cargo node npm python3; do
    command -v "$tool" >/dev/null || { echo "run.sh: $tool not found" >&2; exit 1; }
done

target="$(cargo metadata --format-version 1 --no-deps | python3 -c 'import json,sys; print(json.load(sys.stdin)["target_directory"])')"
mkdir -p "$target"

if ((quick)); then
    criterion_args=(--warm-up-time 1 --measurement-time 2)
    node_args=(--warmup 0.5 --time 1)
else
    criterion_args=()
    node_args=(--warmup 1 --time 3)
fi

echo "==> npm dependencies (bench/)"
if [[ -f bench/package-lock.json ]]; then
    # Reinstall from the lockfile only when node_modules does not match it.
    if ! (cd bench && npm ls --depth=0 >/dev/null 2>&1); then
        (cd bench && npm ci --prefer-offline)
    fi
else
    (cd bench && npm install --prefer-offline)
fi

echo "==> packets"
demo="$target/bench-demo-packet.bin"
no27="$target/bench-full-no27-packet.bin"
cargo run --quiet -p navdata --example make_demo_packet -- "$demo" "$no27"

echo "==> criterion: cargo bench -p navdata --bench navdata -- --noplot ${criterion_args[*]}"
started="$(python3 -c 'import time; print(time.time())')"
cargo bench -p navdata --bench navdata -- --noplot "${criterion_args[@]}"

echo "==> node: npm ar-drone parseNavdata"
node_json="$target/bench-navdata-node.json"
node bench/parse-navdata.js "${node_args[@]}" --json "$node_json" \
    "full_1916=navdata/tests/fixtures/navdata-full-fw2.bin" \
    "demo_packet=$demo" \
    "full_no27=$no27"

cpu="$(sed -n 's/^model name[[:space:]]*:[[:space:]]*//p' /proc/cpuinfo 2>/dev/null | head -n 1)"
export BENCH_TARGET="$target" BENCH_STARTED="$started" BENCH_NODE_JSON="$node_json" BENCH_QUICK="$quick"
export BENCH_MACHINE="$(nproc) cores, ${cpu:-unknown CPU}; $(rustc --version); node $(node --version)"

echo "==> table"
python3 - <<'EOF'
import json, os, sys, time

target = os.environ["BENCH_TARGET"]
started = float(os.environ["BENCH_STARTED"])
quick = os.environ["BENCH_QUICK"] == "1"
with open(os.environ["BENCH_NODE_JSON"]) as f:
    node = json.load(f)["results"]

# (criterion id, ar-drone packet name or None, what is measured)
rows = [
    ("decode/full_1916", "full_1916", "parse, full capture (1916 B, tags 0-27)"),
    ("decode/full_no27", "full_no27", "parse, full capture without tag 27 (1904 B)"),
    ("decode/demo_packet", "demo_packet", "parse, demo-mode packet (500 B, tags 0 and 16)"),
    ("decode/full_view_only", None, "validate only (NavdataView::new_checked), 1916 B"),
    ("emit/full_1916", None, "emit the parsed full capture"),
    ("encode/at_batch", None, "AT batch: REF + PCMD + COMWDG"),
    ("encode/at_batch_20", None, "AT batch: 20 mixed commands"),
    ("decode/at_batch_20", None, "at::parse of the 20-command batch"),
]

def criterion_mean(bench_id):
    path = os.path.join(target, "criterion", *bench_id.split("/"), "new", "estimates.json")
    if not os.path.exists(path):
        sys.exit(f"run.sh: {path} missing: did criterion run {bench_id}?")
    if os.path.getmtime(path) < started:
        sys.exit(f"run.sh: {path} predates this run")
    with open(path) as f:
        return json.load(f)["mean"]["point_estimate"]

def fmt(ns):
    return f"{ns:,.1f}"

table = []
notes = []
for bench_id, packet, what in rows:
    adis = criterion_mean(bench_id)
    if packet is None:
        table.append((bench_id, what, fmt(adis), "-", "-"))
        continue
    n = node[packet]
    ratio = f"{n['ns_per_op'] / adis:,.0f}x"
    js = fmt(n["ns_per_op"])
    if n["outcome"] != "ok":
        js += " (throws)"
        ratio += " (n/a)"
        notes.append(f"ar-drone on {packet}: {n['outcome']} (the timed call includes the throw).")
    table.append((bench_id, what, fmt(adis), js, ratio))

head = ("benchmark", "measures", "ADIS ns/op", "ar-drone ns/op", "ar-drone / ADIS")
widths = [max(len(r[i]) for r in table + [head]) for i in range(len(head))]
def line(r):
    return "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
print(line(head))
print("  ".join("-" * w for w in widths))
for r in table:
    print(line(r))
for n in notes:
    print("note: " + n)

ok = [(b, node[p]["ns_per_op"] / criterion_mean(b)) for b, p, _ in rows if p and node[p]["outcome"] == "ok"]
worst = min(ok, key=lambda x: x[1])
verdict = "met" if worst[1] >= 20 else "NOT met"
goal = f"goal (ADIS at least 20x faster than ar-drone parseNavdata, packets both parse): {verdict}; smallest ratio {worst[1]:,.0f}x ({worst[0]})"
print(goal)

md = [
    f"<!-- written by bench/run.sh{' --quick' if quick else ''} on {time.strftime('%Y-%m-%d %H:%M:%S %Z')} -->",
    f"Command: `bash bench/run.sh{' --quick' if quick else ''}`  ",
    f"Machine: {os.environ['BENCH_MACHINE']}",
    "",
    "| " + " | ".join(head) + " |",
    "|" + "|".join(["---", "---", "---:", "---:", "---:"]) + "|",
]
md += ["| " + " | ".join(f"`{r[0]}`" if i == 0 else c for i, c in enumerate(r)) + " |" for r in table]
md.append("")
md += [f"- {n}" for n in notes]
md.append(f"- {goal}")
out = os.path.join(target, "bench-navdata.md")
with open(out, "w") as f:
    f.write("\n".join(md) + "\n")
print(f"wrote {out}")
EOF
