#!/bin/sh
# Retrain every shipped model from scratch (CPU), then rewrite the golden
# cases of fixtures/shipped/. Run from the repository root:
#     sh tools/train/retrain_all.sh
# One training per class writes its frame, instance and none files; same
# seed -> byte-identical weights on the same CPU family (see
# weights/README.md). Car: the instance head reads [f_j ; max_i f_i] and the
# selection heads train tracklet-blind half the time. Pedestrian and Cyclist: the card's recipe
# (tracklet-blind selection training, the other class's frames pooled in;
# Pedestrian also the crowd augmentation).
set -e
python tools/train/train.py --class Car --seed 0 --instance-concat 1 --sel-blind 0.5 --out-dir weights
python tools/train/train.py --class Pedestrian --seed 0 --sel-blind 0.5 --pool Cyclist --crowd 0.8 --crowd-guests 5 \
    --crowd-spread 2 --out-dir weights
python tools/train/train.py --class Cyclist --seed 0 --sel-blind 0.5 --pool Pedestrian --out-dir weights
python tools/train/export_cases.py   # all nine cases
