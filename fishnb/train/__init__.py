"""Training fishnb's detector (optional extra ``[train]``): YOLO11-pose with a quality head, in two stages.

Stage 1 trains boxes, keypoints and the backbone with ultralytics' trainer;
stage 2 trains only the quality head with every other weight frozen (paper
Sec. 3.1); the result is exported to ONNX for :mod:`fishnb.detect`.  Run
``python -m fishnb.train --help``.  ``fishnb train`` (:mod:`fishnb.train.finetune`)
fine-tunes both models on a user's own annotations within a time budget.
Nothing else in fishnb imports this package (the command imports it when it
runs).

Ultralytics is AGPL-3.0, as fishnb is.
"""

from fishnb.train import offline

offline.configure()
