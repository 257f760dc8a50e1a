#!/usr/bin/env bash
# Regenerate the embedded sample in data/sample (deterministic: the same files on every machine).
# Layout and contents: data/README.md.  Takes about a minute.
set -euo pipefail
cd "$(dirname "$0")"
fishnb synth --out noBG --scene noBG --pairs 2 --seed 1 --image-format jpg --overwrite --no-progress
fishnb synth --out wBG --scene wBG --pairs 2 --seed 2 --image-format jpg --overwrite --no-progress
fishnb synth --out sessions --scene wBG --sessions 5 --days-between 21 --pairs 40 --frames 2 --fps 4 --fish 40,80 \
    --size 1224x1024 --seed 3 --image-format jpg --jpeg-quality 85 --overwrite --no-progress
fishnb synth --out . --keypoints-only --seed 4 --fish 12,12
