#!/usr/bin/env bash
# The whole ADIS test suite: the command the README gives and .ci/run calls.
# Sets up what it needs (scripts/setup.sh), then runs: the ARM firmware and USB image builds (in
# the background), rustfmt, clippy with -D warnings (which also compiles the cargo-fuzz
# targets), the build of the tests; then, once the ARM build is done, every
# unit/property/integration test of the workspace (scripts/run_tests.py) and the no_std builds
# of navdata. Ends with one summary line of the tests run.
set -euo pipefail
cd "$(dirname "$0")/.."
export ADIS_REQUIRE_EXTERNAL=1   # tests that need node/npm fail instead of skipping
export CARGO_TERM_COLOR=never

t0=$SECONDS
# Each step with the time since the start (where a run's minutes go).
step() { printf '\n=== [%dm%02ds] %s\n' $(((SECONDS - t0) / 60)) $(((SECONDS - t0) % 60)) "$*"; }

step "setup"
bash scripts/setup.sh

step "ARM firmware and USB images (chroot-image/build.sh, hard- and soft-float): started beside fmt, clippy and the test build"
# The example lab, copied: its key_file (my-lab.key, beside the copy) is a fresh key made by
# --new-key for this run only; the soft-float build uses the same key. The ARM build has its own
# target directory (target/arm) and compiler (Debian's), so it runs while the host is checked
# and built: its single-threaded link-time optimisations leave a core to them.
lab_dir=$(mktemp -d)
arm_log=$(mktemp)
build_json=$(mktemp)
cp chroot-image/lab.example.toml "$lab_dir/lab.toml"
arm_t0=$SECONDS
# In a session of its own: ended with everything it started if this script stops early.
setsid bash -c 'bash chroot-image/build.sh --lab "$1" --new-key --also-soft-float &&
  bash chroot-image/build.sh --lab "$1" --soft-float' arm "$lab_dir/lab.toml" >"$arm_log" 2>&1 &
arm_pid=$!
trap 'kill -- -"$arm_pid" 2>/dev/null; rm -rf "$lab_dir" "$arm_log" "$build_json"' EXIT
# The ARM build's output, whole, once it ended (its own exit status).
arm_wait() {
  local rc=0
  wait "$arm_pid" || rc=$?
  cat "$arm_log"
  echo "test.sh: the ARM build ended after $((SECONDS - arm_t0)) s (exit $rc)"
  return "$rc"
}

step "cargo fmt --check"
cargo fmt --all -- --check

step "cargo clippy -D warnings (the fuzz targets too: they are workspace members, docs/fuzzing.md)"
cargo clippy --workspace --all-targets --locked -- -D warnings

step "adis with the kinect feature (libfreenect) compiles and passes clippy"
cargo clippy -p adis -p adis-vision --features adis-vision/kinect --all-targets --locked -- -D warnings

step "test executables (cargo test --no-run)"
cargo test --workspace --locked --no-run --message-format=json-render-diagnostics >"$build_json"

step "ARM firmware and USB images: the build started at the beginning"
arm_wait

# One test executable at a time by default, as cargo test runs them: two at once (ADIS_TEST_JOBS=2)
# took the test step from 4 min 55 s to 2 min 51 s on an idle 2-core machine, but the extra
# contention on the real-time tests made three timing-sensitive tests fail in three fresh-clone
# runs (since fixed; docs/benchmarks.md, "The suite now"), so CI keeps the load it was proven on.
jobs=${ADIS_TEST_JOBS:-1}
[[ $jobs =~ ^[1-9][0-9]*$ ]] || { echo "ADIS_TEST_JOBS must be a positive number, not '$jobs'" >&2; exit 2; }
step "tests: every test executable, $jobs at a time (scripts/run_tests.py), and the doc tests"
log=$(mktemp)
# The tests' temporary files (their own folders, the binaries' and the tools' files) go under one
# folder of this run: removed after a passing run, kept after a failed one for a look.
tests_tmp=$(mktemp -d "${TMPDIR:-/tmp}/adis-tests.XXXXXX")
trap 'rm -f "$log"; rm -rf "$lab_dir" "$arm_log" "$build_json"' EXIT  # the ARM build has ended
set +e
# The software-in-the-loop tests fly in real time and mostly wait: let them overlap within an
# executable (8 threads). tee in a process substitution, not a pipe: a process a failed test left running
# holds the output open, and a pipe would wait for it for ever; such leftovers of this clone's
# build are ended after the run.
exec 3> >(tee "$log")
tee_pid=$!
TMPDIR=$tests_tmp python3 scripts/run_tests.py "$build_json" --jobs "$jobs" --durations scripts/test-durations.txt \
  --record target/test-durations.txt -- --test-threads 8 >&3 2>&3
rc=$?
exec 3>&-
left=$(pgrep -f -- "$PWD/target/" || true)
if [[ -n $left ]]; then
  echo "test.sh: ending processes the tests left running: $(echo $left)"
  kill $left 2>/dev/null || true
fi
wait "$tee_pid" 2>/dev/null || true
set -e
passed=$(grep -Eo 'test result: [a-zA-Z]+\. [0-9]+ passed' "$log" | grep -Eo '[0-9]+ passed' | awk '{s+=$1} END {print s+0}')
failed=$(grep -Eo '[0-9]+ failed;' "$log" | awk '{s+=$1} END {print s+0}')
if [[ $rc -ne 0 ]]; then
  echo "tests: $passed passed, $failed failed (their temporary files are kept in $tests_tmp)"
  exit "$rc"
fi
rm -rf "$tests_tmp"

step "navdata without std (host), and for a bare-metal target with core only"
cargo build -p navdata --no-default-features --locked
# Debian's rustc 1.96 + rust-web-src build `core` for thumbv7em-none-eabihf: proof that navdata
# and its dependencies need nothing but core.
PATH=/usr/bin:$PATH RUSTC=/usr/bin/rustc RUSTC_BOOTSTRAP=1 CARGO_TARGET_DIR=target/nostd \
  /usr/bin/cargo build -p navdata --no-default-features --target thumbv7em-none-eabihf \
  -Zbuild-std=core --quiet

step "summary"
echo "tests: $passed passed, $failed failed"
