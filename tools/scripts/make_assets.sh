#!/usr/bin/env bash
# Re-creates everything in assets/trees/yellow.json and assets/models/ with trajguide's own
# commands on simulator data (see assets/README.md). About an hour on 2 cores.
# Usage: tools/scripts/make_assets.sh [WORKDIR]   (default /tmp/trajguide-assets)
set -euo pipefail
cd "$(dirname "$0")/../.."
W=${1:-/tmp/trajguide-assets}
mkdir -p "$W" assets/models assets/trees
cargo build --release -p trajguide-tools
T=./target/release/trajguide
step() { echo "== $*" >&2; "$@"; }
# 1a. The tree the shipped models' training grids were made with: plain survey, depth 2,
#     balanced classes (tests/fixtures/trees/yellow_plain.json).
step $T dataset survey --plain --color yellow --count 40 --seed 11 --output "$W/survey"
step $T threshold train --images "$W/survey" --masks "$W/survey" --name yellow \
    --negatives-per-line 1 --output "$W/yellow_plain.json"
# 1b. The shipped trees: varied surveys without decoys of the tape's hue (200 to learn, 40
#     held out), depth and class ratio auto.
rm -f assets/trees/learned.json
for c in yellow blue red green black; do
  step $T dataset survey --color $c --count 200 --seed 21 --no-decoys --output "$W/s_$c"
  step $T dataset survey --color $c --count 40 --seed 901 --no-decoys --output "$W/h_$c"
  step $T threshold train --images "$W/s_$c" --masks "$W/s_$c" --holdout "$W/h_$c" \
      --max-depth auto --negatives-per-line auto --name $c \
      --append assets/trees/learned.json --output assets/trees/learned.json
done
step $T threshold train --images "$W/s_yellow" --masks "$W/s_yellow" --holdout "$W/h_yellow" \
    --max-depth auto --negatives-per-line auto --name yellow --output assets/trees/yellow.json
# 2. Demonstrations: a late, noisy expert drives 60 generated tracks (random:1000..1059) in
#    randomised worlds (speeds, frame rates, hard: tracks, gaps, camera); rows are labelled by
#    an ideal expert, preprocessed with the plain tree. Both networks learn from them.
step $T dataset synth --vary --tracks 60 --frames 40000 --tree "$W/yellow_plain.json" \
    --seed 1000 --output "$W/vary.csv"
# The conversion loop below calibrates each model on "$W/$a.csv".
cp "$W/vary.csv" "$W/mlp.csv"
cp "$W/vary.csv" "$W/cnn.csv"
# 3. Networks (candle, CPU), with the paper's settings and mirroring.
step $T train --arch mlp --data "$W/vary.csv" --mirror --lr 3e-4 --epochs 45 --patience 8 \
    --output "$W/mlp.safetensors"
step $T train --arch cnn --data "$W/vary.csv" --mirror --lr 3e-4 --epochs 30 --patience 8 \
    --output "$W/cnn.safetensors"
# 4. Conversion: f32 and int8 (calibrated on the training data).
for a in mlp cnn; do
    step $T convert --input "$W/$a.safetensors" --tree "$W/yellow_plain.json" \
        --output "assets/models/${a}_f32.tgm"
    step $T convert --input "$W/$a.safetensors" --tree "$W/yellow_plain.json" \
        --precision i8 --calibration "$W/$a.csv" --output "assets/models/${a}_i8.tgm"
    cp "$W/$a.loss.png" "assets/models/${a}_loss.png"
    cp "$W/$a.loss.csv" "assets/models/${a}_loss.csv"
    cp "$W/$a.metrics.json" "assets/models/${a}_metrics.json"
done
