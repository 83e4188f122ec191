#!/usr/bin/env bash
# NeRF on lego at 100x100 (downscale 8) on this machine's cores, the vanilla field (course preset) or, with
# MODEL=hash, the hash-grid field, both with NeRF's coarse + fine sampling (bench/nerf/lego_full.sh measures
# the default, occupancy-grid marching, at full resolution):
# trains for a wall-clock budget, keeping a checkpoint snapshot every few minutes, then renders the test
# views for each snapshot (PSNR/SSIM versus training time) and writes an orbit GIF of the final model.
#
#   bench/nerf/lego.sh [OUT] [BUDGET_MIN] [SNAPSHOT_MIN]
# Environment: CAIRN_DATA (dataset root, default ../shared/data), EVAL_EVERY (render every N-th test view
# for intermediate snapshots; the final one is always rendered on all 25), MODEL (vanilla or hash),
# CARGO_TARGET_DIR (where the binary is built; default ROOT/target), LR_DECAY_STEPS (vanilla: the steps over
# which the learning rate falls tenfold), LR and BATCH_RAYS (vanilla), SHARED (1: one field
# in both passes, 0: two; default 1 for vanilla, 0 for hash), CAIRN_NERF_GEMM=f32 (the f32 products instead of bf16 AMX).
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
DATA=${CAIRN_DATA:-$ROOT/../shared/data}/nerf-synthetic-lego
OUT=${1:-/tmp/cairn-lego}
BUDGET=${2:-30}
SNAP=${3:-5}
EVAL_EVERY=${EVAL_EVERY:-5}
BIN=${CAIRN_BIN:-${CARGO_TARGET_DIR:-$ROOT/target}/release/cairn}
MODEL=${MODEL:-vanilla}
if [ "$MODEL" = hash ]; then
  # Instant-NGP's learning rate (the CLI's default for hash), decaying slowly over the short budget.
  # Two fields: one shared by both passes trained worse here (BENCHMARKS.md), so SHARED defaults to 0.
  FIELD_ARGS=(--model hash --sampler hierarchical --batch-rays 1024 --lr-decay-steps 20000)
  [ "${SHARED:-0}" = 1 ] && FIELD_ARGS+=(--shared-field)
else
  # One field for both passes (SHARED=0: the paper's two) and a larger step than the paper's 5e-4,
  # falling tenfold over about the steps a 30-minute run makes here (BENCHMARKS.md: 700-step comparisons).
  FIELD_ARGS=(--model vanilla --batch-rays "${BATCH_RAYS:-512}" --lr "${LR:-2e-3}" --lr-decay-steps "${LR_DECAY_STEPS:-8000}")
  [ "${SHARED:-1}" = 1 ] && FIELD_ARGS+=(--shared-field)
fi
[ -x "$BIN" ] || CARGO_BUILD_JOBS=${CARGO_BUILD_JOBS:-1} cargo build --release -p cairn --manifest-path "$ROOT/Cargo.toml"

if [ ! -f "$OUT/checkpoint.bin" ] || [ -n "${RESUME:-}" ]; then
  "$BIN" nerf train --data "$DATA" --downscale 8 --out "$OUT" --steps 1000000 \
    --n-coarse 32 --n-fine 32 "${FIELD_ARGS[@]}" \
    --precrop-steps 200 --val-every 1000 --ckpt-every 100 --snapshot-every-min "$SNAP" \
    --time-budget-min "$BUDGET" ${RESUME:+--resume}
fi

# Transforms files with all the test views that have images, and every EVAL_EVERY-th of them.
python3 "$ROOT/bench/nerf/test_views.py" "$DATA" "$OUT" "$EVAL_EVERY"

echo "checkpoint,step,train_s,views,mean_psnr,mean_ssim"
for ck in "$OUT"/snapshots/*.bin "$OUT/checkpoint.bin"; do
  [ -f "$ck" ] || continue
  name=$(basename "$ck" .bin)
  cams="$OUT/test_subset.json"
  [ "$ck" = "$OUT/checkpoint.bin" ] && cams="$OUT/test_all.json"
  dest="$OUT/eval/$name"
  [ -f "$dest/metrics.json" ] || "$BIN" nerf render --checkpoint "$ck" --cameras "$cams" --out "$dest" >/dev/null
  python3 -c "import json,sys; m=json.load(open(sys.argv[1])); print(f\"$name,{m['checkpoint_step']},{m['checkpoint_seconds']:.0f},{len(m['frames'])},{m['mean_psnr']:.2f},{m['mean_ssim']:.4f}\")" "$dest/metrics.json"
done
[ -f "$OUT/orbit.gif" ] || "$BIN" nerf orbit --checkpoint "$OUT/checkpoint.bin" --out "$OUT/orbit.gif" --frames 12 --size 80
