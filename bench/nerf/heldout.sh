#!/usr/bin/env bash
# Issue 9's held-out figures with the default radiance field (hash grid + occupancy marching):
#   fern   LLFF fern: train on all images but every 8th, render and score the held-out ones (image000, 008, 016);
#   temple photos to radiance field with Cairn alone: `cairn reconstruct` on middlebury-templeRing, then
#          `cairn nerf train --format colmap` on its output holding out every 8th image, held-out PSNR/SSIM,
#          and an orbit GIF around the training cameras.
#
#   bench/nerf/heldout.sh fern|temple [OUT] [BUDGET_MIN]
# Environment: CAIRN_DATA (dataset root, default ../shared/data), CARGO_TARGET_DIR (where the binary is built).
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
DATA=${CAIRN_DATA:-$ROOT/../shared/data}
SCENE=${1:?fern or temple}
OUT=${2:-/tmp/cairn-$SCENE}
BUDGET=${3:-10}
BIN=${CAIRN_BIN:-${CARGO_TARGET_DIR:-$ROOT/target}/release/cairn}
[ -x "$BIN" ] || CARGO_BUILD_JOBS=${CARGO_BUILD_JOBS:-1} cargo build --release -p cairn --manifest-path "$ROOT/Cargo.toml"
mkdir -p "$OUT"

case "$SCENE" in
  fern)
    # The shared fern keeps only images_8 (504x378), which the LLFF reader takes for downscale 8.
    SRC=$DATA/llff-fern; FORMAT=llff; TRAIN_ARGS=(--downscale 8) ;;
  temple)
    SRC=$OUT/sfm; FORMAT=colmap; TRAIN_ARGS=()
    if [ ! -f "$SRC/report/summary.json" ]; then
      /usr/bin/time -f "reconstruct: %e s, %M KiB" "$BIN" reconstruct --images "$DATA/middlebury-templeRing" --out "$SRC"
    fi ;;
  *) echo "unknown scene $SCENE (fern or temple)" >&2; exit 2 ;;
esac

if [ ! -f "$OUT/nerf/checkpoint.bin" ]; then
  /usr/bin/time -f "train: %e s, %M KiB" "$BIN" nerf train --data "$SRC" --format "$FORMAT" --holdout-every 8 \
    --out "$OUT/nerf" --time-budget-min "$BUDGET" --lr-decay-steps "${LR_DECAY_STEPS:-4000}" --val-every 0 --ckpt-every 500 \
    "${TRAIN_ARGS[@]}"
fi
"$BIN" nerf render --checkpoint "$OUT/nerf/checkpoint.bin" --data "$SRC" --format "$FORMAT" --holdout-every 8 \
  --out "$OUT/heldout"
python3 -c "import json,sys; m=json.load(open(sys.argv[1])); [print(f\"  {f['name']}: {f['psnr']:.2f} dB, SSIM {f['ssim']:.4f}\") for f in m['frames']]" "$OUT/heldout/metrics.json"
if [ "$SCENE" = temple ]; then
  "$BIN" nerf orbit --checkpoint "$OUT/nerf/checkpoint.bin" --data "$SRC" --format colmap --frames 24 --size 160 \
    --out "$OUT/orbit.gif"
fi
