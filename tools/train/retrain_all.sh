#!/bin/sh
# Retrain every shipped model from scratch (CPU), then rewrite the golden
# cases of fixtures/shipped/. Run from the repository root:
#     sh tools/train/retrain_all.sh
# One training per class writes its frame, instance and none files; same
# seed -> byte-identical weights (see weights/README.md).
set -e
python tools/train/train.py --class Car --seed 0 --out-dir weights
python tools/train/export_cases.py --names car_frame,car_instance,car_none
