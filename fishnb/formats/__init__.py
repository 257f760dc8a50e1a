"""File formats at the edge: fishnb's ``rig.json`` (:mod:`fishnb.formats.rig_file`) and the calibration and annotation
formats of other tools: OpenCV, StereoMorph, VIAME/DIVE, EventMeasure, MATLAB, COCO keypoints, YOLO-pose, DeepLabCut.

Readers turn each into fishnb's own objects (a :class:`fishnb.rig.StereoRig`,
a :class:`fishnb.geometry.dlt.DLTRig`, a stereo keypoint table with the
columns of :mod:`fishnb.lengths`, or labelled single images,
:class:`fishnb.formats.annotations.LabelledImage`); writers go back.
:mod:`fishnb.formats.detect` recognises a calibration or keypoint input by
its content, :func:`read_annotations` an annotation set.
"""

from fishnb.formats.annotations import (
    Annotations,
    LabelledImage,
    annotations_table,
    detections_as_images,
    parse_keypoint_map,
    read_quality_sidecar,
)
from fishnb.formats.coco import read_coco, write_coco
from fishnb.formats.deeplabcut import read_deeplabcut
from fishnb.formats.detect import (
    annotation_kind, calibration_kind, keypoints_kind, load_calibration, read_annotations, read_stereo_keypoints,
)
from fishnb.formats.eventmeasure import read_eventmeasure
from fishnb.formats.matlab import load_matlab
from fishnb.formats.opencv import load_opencv, save_opencv
from fishnb.formats.rig_file import load_rig, save_rig
from fishnb.formats.stereomorph import (
    load_stereomorph_calibration,
    load_stereomorph_shape,
    read_stereomorph_shapes,
    save_stereomorph_calibration,
    write_stereomorph_shapes,
)
from fishnb.formats.viame import (
    read_viame,
    read_viame_annotations,
    read_viame_stereo,
    viame_keypoints,
    write_viame,
    write_viame_detections,
)
from fishnb.formats.yolo import read_yolo, write_yolo

__all__ = [
    "Annotations",
    "LabelledImage",
    "annotation_kind",
    "annotations_table",
    "calibration_kind",
    "detections_as_images",
    "keypoints_kind",
    "load_calibration",
    "load_matlab",
    "load_opencv",
    "load_rig",
    "load_stereomorph_calibration",
    "load_stereomorph_shape",
    "parse_keypoint_map",
    "read_annotations",
    "read_coco",
    "read_deeplabcut",
    "read_eventmeasure",
    "read_quality_sidecar",
    "read_stereo_keypoints",
    "read_stereomorph_shapes",
    "read_viame",
    "read_viame_annotations",
    "read_viame_stereo",
    "read_yolo",
    "save_opencv",
    "save_rig",
    "save_stereomorph_calibration",
    "viame_keypoints",
    "write_coco",
    "write_stereomorph_shapes",
    "write_viame",
    "write_viame_detections",
    "write_yolo",
]
