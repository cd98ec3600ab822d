#!/bin/sh
# Builds the seed corpora of the fuzz targets from the project's real files
# (fuzz/corpus/, not committed): the shipped weights and fixture cases, the
# head of real KITTI text files, and a short record made by `track`.
# Usage: fuzz/seed.sh  (from anywhere; needs ../shared/data/kitti)
set -eu
here=$(cd "$(dirname "$0")" && pwd)
root=$(dirname "$here")
kitti=${KITTI:-$root/../shared/data/kitti}
corpus=$here/corpus
mkdir -p "$corpus/weights_step" "$corpus/case_verify" "$corpus/kitti_text" \
    "$corpus/record_replay" "$corpus/c_step"

# Weights: the shipped models and the smallest fixture models.
cp "$root"/weights/*.safetensors "$corpus/weights_step/"
for dir in motion3d_frame motion2d_instance appearance3d_none; do
    cp "$root/fixtures/$dir/weights.safetensors" "$corpus/weights_step/$dir.safetensors"
done

# Cases of the shipped model's branches (motion only).
for case in "$root"/fixtures/motion3d_frame/*.case.safetensors \
    "$root"/fixtures/motion2d_instance/*.case.safetensors; do
    name=$(basename "$(dirname "$case")")_$(basename "$case")
    cp "$case" "$corpus/case_verify/$name"
done

# KITTI text: the first byte selects the parser (see kitti_text.rs).
seed_text() { # selector name file lines
    { printf "\\$(printf '%03o' "$1")"; head -n "$4" "$3"; } > "$corpus/kitti_text/$2"
}
seed_text 0 detections "$kitti/detections/pointrcnn/Car/0000.txt" 40
seed_text 1 labels "$kitti/labels/0000.txt" 40
seed_text 2 results "$kitti/labels/0002.txt" 40
seed_text 3 calib "$kitti/calib/0000.txt" 10
seed_text 4 seqmap "$kitti/splits/train.seqmap" 20

# A record of the first 5 frames of sequence 0000 with the shipped model
# (track refuses detections past the seqmap's frames, so a data directory
# with only those detections).
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
printf '0000 empty 000000 5\n' > "$tmp/five.seqmap"
mkdir -p "$tmp/data/detections/pointrcnn/Car"
ln -s "$kitti/calib" "$tmp/data/calib"
awk -F, '$1 < 5' "$kitti/detections/pointrcnn/Car/0000.txt" \
    > "$tmp/data/detections/pointrcnn/Car/0000.txt"
(cd "$root" && cargo run --quiet -- track --data "$tmp/data" \
    --seqmap "$tmp/five.seqmap" --class Car --tracker autoselect \
    --weights weights/car_frame.safetensors --out "$tmp/out" \
    --record "$corpus/record_replay/five_frames.asrec" > /dev/null)

# The same record as format version 2, which has no header or frame
# checksums, so mutated inputs still reach the replay. Each checksum is
# found where the SHA-256 of the bytes since the region's start is stored.
hex_at() { # file offset length
    od -An -tx1 -j "$2" -N "$3" "$1" | tr -d ' \n'
}
v3=$corpus/record_replay/five_frames.asrec
size=$(wc -c < "$v3")
v2=$corpus/record_replay/five_frames_v2.asrec
start=0
pos=12
: > "$v2"
while [ "$pos" -le $((size - 37 - 32)) ]; do
    sum=$(tail -c +$((start + 1)) "$v3" | head -c $((pos - start)) | sha256sum | cut -c1-64)
    if [ "$sum" = "$(hex_at "$v3" "$pos" 32)" ]; then
        tail -c +$((start + 1)) "$v3" | head -c $((pos - start)) >> "$v2"
        start=$((pos + 32))
        pos=$start
    fi
    pos=$((pos + 1))
done
tail -c +$((start + 1)) "$v3" >> "$v2"
printf '\002' | dd of="$v2" bs=1 seek=8 conv=notrunc status=none

# The C step: a few structured byte strings (flags, counts, values).
head -c 512 /dev/zero > "$corpus/c_step/zeros"
printf '\000\002\000' > "$corpus/c_step/two_zero_detections"
head -c 2048 "$corpus/weights_step/car_frame.safetensors" > "$corpus/c_step/bytes"
echo "seed corpora in $corpus"
