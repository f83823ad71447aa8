#!/bin/sh
# Renders the frames of labs/replay-lab.toml: two ceiling cameras filming the markers of
# labs/replay-scenario.toml for 6 s, camera 1 at 30 fps, camera 2 at 25 fps starting 13 ms
# later (out of phase, as real cameras are). Each folder gets its timestamps.txt (the frames'
# capture times), so the cameras replay in step. About 160 MB of PNG files (3 minutes with a debug build of adis); not committed.
#
#   sh labs/replay-frames.sh [ADIS]       # ADIS: the adis binary (default: adis on the PATH)
set -e
ADIS=${1:-adis}
cd "$(dirname "$0")"
rm -rf replay
"$ADIS" render --camera sim-cam1.toml --scenario replay-scenario.toml \
    --frames 180 --rate-hz 30 --seed 1 --out replay/cam1
"$ADIS" render --camera sim-cam2.toml --scenario replay-scenario.toml \
    --frames 150 --rate-hz 25 --start-s 0.013 --seed 2 --out replay/cam2
