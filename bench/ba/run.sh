#!/usr/bin/env bash
# Cairn's `cairn ba` against Ceres (Debian's libceres-dev) on the real BAL problems, same files, same
# thread count, every linear solver. Prints final costs, iterations, wall time, peak memory and the
# time ratio Cairn / Ceres for each.
#
# Usage: bench/ba/run.sh [THREADS]   (default 2; CAIRN_DATA overrides the data folder)
set -euo pipefail
cd "$(dirname "$0")/../.."
THREADS="${1:-2}"
DATA="${CAIRN_DATA:-../shared/data}"
TARGET="${CARGO_TARGET_DIR:-target}"
BUILD="$TARGET/bench-ba"
mkdir -p "$BUILD"

if ! [ -e /usr/include/ceres/ceres.h ]; then
  echo "installing libceres-dev (apt)" >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq && apt-get install -y -qq libceres-dev g++ >/dev/null
fi
if ! [ -x "$BUILD/ceres_bal" ] || [ bench/ba/ceres_bal.cc -nt "$BUILD/ceres_bal" ]; then
  echo "building the Ceres reference solver" >&2
  g++ -O3 -DNDEBUG -std=c++17 bench/ba/ceres_bal.cc -o "$BUILD/ceres_bal" \
    -I/usr/include/eigen3 $(pkg-config --cflags --libs libglog 2>/dev/null || echo -lglog) -lceres \
    -lgflags -lpthread
fi
cargo build --release -q -p cairn
CAIRN="$TARGET/release/cairn"

# Runs a command under /usr/bin/time; prints "WALL_S PEAK_KB CPU_S" on fd 3, the command's output on stdout.
measure() {
  local tf
  tf=$(mktemp)
  /usr/bin/time -f "%e %M %U %S" -o "$tf" "$@"
  awk '{ printf "%s %s %.2f\n", $1, $2, $3 + $4 }' "$tf" >&3
  rm -f "$tf"
}

printf "%-26s %-9s | %-12s %5s %7s %7s %7s | %-12s %5s %7s %7s %7s | %5s %5s\n" problem solver \
  "ceres cost" iters wall_s cpu_s peak_MB "cairn cost" iters wall_s cpu_s peak_MB ratio cpu_r
for f in problem-49-7776-pre.txt problem-21-11315-pre.txt; do
  for solver in dense sparse iterative; do
    cm=$( { measure "$BUILD/ceres_bal" "$DATA/bal/$f" --solver $solver --threads "$THREADS" \
      > "$BUILD/ceres-$f-$solver.log"; } 3>&1 ) || true
    read -r c_wall c_kb c_cpu <<<"$cm"
    read -r _ _ c_init _ c_final _ c_iter _ _ <<<"$(grep '^ceres:' "$BUILD/ceres-$f-$solver.log")"
    km=$( { measure "$CAIRN" ba "$DATA/bal/$f" --solver $solver --threads "$THREADS" \
      > "$BUILD/cairn-$f-$solver.log"; } 3>&1 )
    read -r k_wall k_kb k_cpu <<<"$km"
    last=$(tail -1 "$BUILD/cairn-$f-$solver.log")
    k_final=$(sed -E 's/.*final cost ([^,]+),.*/\1/' <<<"$last")
    k_iter=$(sed -E 's/.*iterations ([0-9]+).*/\1/' <<<"$last")
    ratio=$(awk -v a="$k_wall" -v b="$c_wall" 'BEGIN { printf "%.2f", a / b }')
    cpu_ratio=$(awk -v a="$k_cpu" -v b="$c_cpu" 'BEGIN { printf "%.2f", a / b }')
    printf "%-26s %-9s | %-12s %5s %7s %7s %7.1f | %-12s %5s %7s %7s %7.1f | %5s %5s\n" "$f" $solver \
      "$c_final" "$c_iter" "$c_wall" "$c_cpu" "$(awk -v k="$c_kb" 'BEGIN{print k/1024}')" \
      "$k_final" "$k_iter" "$k_wall" "$k_cpu" "$(awk -v k="$k_kb" 'BEGIN{print k/1024}')" "$ratio" "$cpu_ratio"
  done
done
