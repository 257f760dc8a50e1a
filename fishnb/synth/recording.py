"""Synthetic stereo recordings: one clip of the synthetic aquarium written as two videos with a known frame offset.

The clip is rendered as a dataset (:func:`fishnb.synth.synthesize`, one
session, one clip of consecutive frames) into a temporary folder, then
encoded losslessly (FFV1 in Matroska, OpenCV's FFmpeg backend).  Left frame
``i`` shows the instant of right frame ``i + offset_frames``, as when the
right camera was started ``offset_frames`` frames earlier.  A torch is
flashed into the tank one frame after both cameras run, as people do to
synchronise cameras by hand; :func:`fishnb.video.estimate_offset` finds the
offset from it and from the fish's motion.
"""

import json
import tempfile
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from fishnb import output
from fishnb.errors import FishnbInputError
from fishnb.synth.dataset import SynthOptions, synth_provenance, synthesize
from fishnb.synth.pair import SIDES
from fishnb.validate import read_image

FOURCC = "FFV1"
SUFFIX = ".mkv"
OFFSET_FRAMES = 3  # the right camera this many frames ahead, by default


def recording_files(side_by_side: bool) -> list[str]:
    videos = [f"stereo{SUFFIX}"] if side_by_side else [f"{side}{SUFFIX}" for side in SIDES]
    return [*videos, "rig.json", "recording.json"]


def _flash(image: np.ndarray) -> np.ndarray:
    """The frame lit by a torch: halfway to white."""
    return (image.astype(np.uint16) + 255) // 2


def write_video(path: Path, frames: list[np.ndarray], fps: float) -> None:
    """Encode BGR ``frames`` losslessly into ``path``, atomically."""
    height, width = frames[0].shape[:2]
    with output.atomic_path(path) as temp:
        writer = cv2.VideoWriter(str(temp), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*FOURCC), fps, (width, height))
        if not writer.isOpened():
            raise FishnbInputError(f"{path}: OpenCV cannot write {FOURCC} video here (an OpenCV without FFmpeg?)")
        for frame in frames:
            writer.write(frame)
        writer.release()


def synthesize_recording(out, options: SynthOptions, rig=None, size=None, offset_frames: int = OFFSET_FRAMES, side_by_side: bool = False,
                         overwrite: bool = False, progress: bool = False, provenance: output.Provenance | None = None) -> dict:
    """Write a recording of ``options.frames`` frames per camera into ``out``; returns its description (also ``recording.json``).

    ``out`` holds ``left.mkv`` and ``right.mkv`` (or ``stereo.mkv``, both
    cameras side by side, with ``side_by_side``; its offset is 0), the
    ``rig.json`` it was rendered with and ``recording.json`` (frame rate,
    frames, the true offset, the session date).  ``options.sessions`` and
    ``options.pairs`` are ignored: one clip of the first session is rendered.
    """
    offset_frames = 0 if side_by_side else int(offset_frames)
    frames = options.frames
    if size is not None and (size[0] % 2 or size[1] % 2):
        raise FishnbInputError(f"--size {size[0]}x{size[1]}: a video's width and height must be even (FFmpeg's FFV1 drops an odd row or column)")
    if frames < abs(offset_frames) + 3:
        raise FishnbInputError(f"--frames ({frames}) must exceed the offset ({abs(offset_frames)}) by at least 3: "
                               "both cameras need the torch flash and frames around it")
    rendered = frames + abs(offset_frames)
    first_left, first_right = max(offset_frames, 0), max(-offset_frames, 0)
    flashed = max(first_left, first_right) + 1  # the rendered frame of the flash: the second one both cameras have
    settings = {**synth_provenance(options, rig, size).settings, "offset_frames": offset_frames, "side_by_side": side_by_side}
    provenance = provenance or output.Provenance("fishnb.synth.synthesize_recording", settings)
    with output.claim(out, provenance, folder=True, overwrite=overwrite) as target:
        target.plan(recording_files(side_by_side))
        with tempfile.TemporaryDirectory(prefix="fishnb-recording-") as tmp:
            clip = replace(options, pairs=rendered, frames=rendered, sessions=1, image_format="png")
            synthesize(Path(tmp) / "frames", clip, rig=rig, size=size, progress=progress)
            images = {side: [read_image(path) for path in sorted((Path(tmp) / "frames" / "images" / side).iterdir())] for side in SIDES}
            for side in SIDES:
                images[side][flashed] = _flash(images[side][flashed])
            left = images["left"][first_left:first_left + frames]
            right = images["right"][first_right:first_right + frames]
            if side_by_side:
                write_video(target.path / f"stereo{SUFFIX}", [np.hstack(pair) for pair in zip(left, right)], options.fps)
            else:
                write_video(target.path / f"left{SUFFIX}", left, options.fps)
                write_video(target.path / f"right{SUFFIX}", right, options.fps)
            output.write_text(target.path / "rig.json", (Path(tmp) / "frames" / "rig.json").read_text())
            session = json.loads((Path(tmp) / "frames" / "meta.json").read_text())["sessions"][0]["session"]
        description = {"fps": options.fps, "frames": frames, "offset_frames": offset_frames, "side_by_side": side_by_side,
                       "flash_left_frame": flashed - first_left, "session": session, "seed": options.seed, "scene": options.scene}
        output.write_json(target.path / "recording.json", description)
    return description
