#!/usr/bin/env bash
# The paper's recipe on one GPU: stage 1 on whole 1024 images with YOLO11s (Sec. 3.1), then the quality head, the
# keypoint stage, the export and the held-out evaluation - about 10 minutes on one H100-class GPU with 16 CPU cores
# (synthesis and ultralytics' augmentation run on the CPUs).  Run it from the repository root, in an environment with
# the training extra (pip install -r environment.txt -r fishnb/train/requirements.txt):
#
#     bash fishnb/train/gpu_recipe.sh [DATA_DIR] [RUN_DIR]
#
# From scratch, as the paper; INIT=data/models/fishnb-yolo11n-pose-quality.onnx continues the shipped detector
# instead (its scale, n).
set -euo pipefail
data=${1:-gpu-data}
run=${2:-runs/gpu}
init=${INIT:-}
workers=${WORKERS:-8}
for spec in "train-noBG noBG 300 301" "train-wBG wBG 300 302" "heldout-noBG noBG 20 501" "heldout-wBG wBG 20 502"; do
    set -- $spec
    [ -f "$data/$1/meta.json" ] || fishnb synth --out "$data/$1" --scene "$2" --pairs "$3" --seed "$4" --image-format jpg --workers "$workers" --no-progress
done
scale=(--scale s)
[ -n "$init" ] && scale=(--init "$init")   # an exported detector fixes the scale
python -m fishnb.train --data "$data/train-noBG" "$data/train-wBG" --eval "$data/heldout-noBG" "$data/heldout-wBG" --out "$run" \
    "${scale[@]}" --device 0 --crop 0 --imgsz 1024 --epochs 60 --close-mosaic 10 --batch 32 --workers "$workers" \
    --quality-epochs 30 --quality-balance --kp-epochs 30 --kp-batch 256 --kp-lr 6e-3 --model-out "$run/published/fishnb-detector.onnx"
