#!/bin/sh
# Held-out evaluation of one class's three models against the Kalman
# baseline, with the project's own tools only (release engine: track + eval).
# Run from the repository root after `cargo build --release`:
#     sh tools/train/heldout.sh Car weights /tmp/heldout [weights/heldout.seqmap]
# Writes OUT/<tracker>/ (KITTI results), OUT/<tracker>.json (metrics at
# 3D IoU 0.25, 0.5, 0.7) and prints the evaluator's tables. AUTOSELECT_BIN
# overrides the engine binary; EVAL_ARGS adds eval flags (e.g. --stable-means).
set -e
C=${1:?class}
W=${2:?weights directory}
O=${3:?output directory}
S=${4:-weights/heldout.seqmap}
B=${AUTOSELECT_BIN:-target/release/autoselect}
c=$(echo "$C" | tr 'A-Z' 'a-z')
$B track --class "$C" --tracker kalman --seqmap "$S" --out "$O/kalman" >/dev/null
for m in frame instance none; do
    $B track --class "$C" --tracker autoselect --weights "$W/${c}_$m.safetensors" --seqmap "$S" \
        --out "$O/$m" >/dev/null
done
for r in kalman frame instance none; do
    echo "== $r"
    $B eval --class "$c" --seqmap "$S" --iou 0.25,0.5,0.7 --json "$O/$r.json" $EVAL_ARGS "$O/$r"
done
