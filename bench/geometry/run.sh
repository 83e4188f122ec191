#!/usr/bin/env bash
# Cairn vs OpenCV vs PoseLib on the same seeded synthetic problems (see README.md).
# Usage: bench/geometry/run.sh          (REPS=5 calls per problem, ROUNDS=3 interleaved rounds by default;
#                                        COUNT problems per estimator and outlier level, 10 by default;
#                                        BENCH_OUT to choose the output folder)
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
venv="$here/.venv"
reps="${REPS:-5}"
rounds="${ROUNDS:-3}"
count="${COUNT:-10}"
out="${BENCH_OUT:-$here/out}"
mkdir -p "$out"
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
fi
"$venv/bin/pip" install -q "opencv-python-headless==5.1.0.95" "poselib==2.0.5" "numpy==2.4.6"
cd "$root"
cargo build --release -p cairn-geometry --example bench_geometry
bin="${CARGO_TARGET_DIR:-$root/target}/release/examples/bench_geometry"
"$bin" export "$out/problems.txt" "$count"
"$venv/bin/python" "$here/bench.py" "$out/problems.txt" "$out/cairn.txt" --reps "$reps" \
    --bin "$bin" --rounds "$rounds" | tee "$out/table.txt"
