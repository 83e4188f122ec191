#!/usr/bin/env bash
# Issue 9's lego benchmark: the hash-grid field with occupancy-grid marching (the defaults of `cairn nerf
# train`) on the full 800x800 images, for a wall-clock budget on this machine's cores, keeping a checkpoint
# snapshot every few minutes; then renders the test views for each snapshot, prints PSNR/SSIM against
# training time, draws the curve (OUT/curve.png) and an orbit GIF of the final model.
#
#   bench/nerf/lego_full.sh [OUT] [BUDGET_MIN] [SNAPSHOT_MIN]
# Environment: CAIRN_DATA (dataset root, default ../shared/data), EVAL_EVERY (render every N-th test view
# for the snapshots; the final checkpoint and the one nearest 10 minutes are rendered on all 25),
# LR_DECAY_STEPS (steps over which the learning rate falls tenfold), SAMPLES (samples per step),
# CARGO_TARGET_DIR (where the binary is built; default ROOT/target).
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
DATA=${CAIRN_DATA:-$ROOT/../shared/data}/nerf-synthetic-lego
OUT=${1:-/tmp/cairn-lego-full}
BUDGET=${2:-30}
SNAP=${3:-2.5}
EVAL_EVERY=${EVAL_EVERY:-5}
BIN=${CAIRN_BIN:-${CARGO_TARGET_DIR:-$ROOT/target}/release/cairn}
[ -x "$BIN" ] || CARGO_BUILD_JOBS=${CARGO_BUILD_JOBS:-1} cargo build --release -p cairn --manifest-path "$ROOT/Cargo.toml"

if [ ! -f "$OUT/checkpoint.bin" ] || [ -n "${RESUME:-}" ]; then
  /usr/bin/time -v -o "$OUT.time" "$BIN" nerf train --data "$DATA" --out "$OUT" --steps 10000000 \
    --lr-decay-steps "${LR_DECAY_STEPS:-10000}" --samples-per-step "${SAMPLES:-65536}" \
    --val-every 0 --ckpt-every 500 --snapshot-every-min "$SNAP" \
    --time-budget-min "$BUDGET" ${RESUME:+--resume}
  grep -E "Maximum resident|Elapsed" "$OUT.time" || true
fi

python3 "$ROOT/bench/nerf/test_views.py" "$DATA" "$OUT" "$EVAL_EVERY"

# The snapshot taken nearest after 10 minutes is scored on all test views too (the issue's first goal).
ten=$(ls "$OUT"/snapshots/*.bin 2>/dev/null | awk -F_ '{s=$NF; sub(/s\.bin$/,"",s); if (s+0 >= 600 && !f) {print; f=1}}' || true)
echo "checkpoint,step,train_s,views,mean_psnr,mean_ssim,render_s"
metrics=()
for ck in "$OUT"/snapshots/*.bin "$OUT/checkpoint.bin"; do
  [ -f "$ck" ] || continue
  name=$(basename "$ck" .bin)
  runs=("$OUT/test_subset.json:$OUT/eval/$name")
  if [ "$ck" = "$OUT/checkpoint.bin" ] || [ "$ck" = "$ten" ]; then runs+=("$OUT/test_all.json:$OUT/eval/${name}_all"); fi
  for r in "${runs[@]}"; do
    cams=${r%%:*}; dest=${r#*:}
    [ -f "$dest/metrics.json" ] || "$BIN" nerf render --checkpoint "$ck" --cameras "$cams" --out "$dest" >/dev/null
    python3 -c "import json,sys; m=json.load(open(sys.argv[1])); print(f\"$(basename "$dest"),{m['checkpoint_step']},{m['checkpoint_seconds']:.0f},{len(m['frames'])},{m['mean_psnr']:.2f},{m['mean_ssim']:.4f},{m['render_seconds']:.1f}\")" "$dest/metrics.json"
    [ "$cams" = "$OUT/test_subset.json" ] && metrics+=("$dest/metrics.json")
  done
done
"$BIN" nerf curve "${metrics[@]}" --out "$OUT/curve.png" --title "lego 800x800, every ${EVAL_EVERY}th test view"
[ -f "$OUT/orbit.gif" ] || "$BIN" nerf orbit --checkpoint "$OUT/checkpoint.bin" --out "$OUT/orbit.gif" --frames 24 --size 200
