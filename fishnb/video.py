"""Stereo recordings on video: open and check two synchronised videos (or one side-by-side video), find the frame
offset between the cameras, and sample frames as stereo pairs that :func:`fishnb.stereo.measure_pairs` measures.

Two cameras started by hand do not start on the same frame: left frame ``i``
shows the instant of right frame ``i + offset``.  :func:`estimate_offset`
finds ``offset`` from the videos alone, by cross-correlating how much each
picture changes from one frame to the next (the mean absolute difference of
consecutive, downsampled grey frames): fish swimming, a hand in the water or
a torch flashed at the start change both views at the same instants.  The
idea is that of Ushizaki, Okatani and Deguchi, "Video synchronization based
on co-occurrence of appearance changes in video sequences" (ICPR 2006).
"""

import os
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fishnb.errors import FishnbInputError
from fishnb.stereo.run import StereoPair

VIDEO_SUFFIXES = (".mp4", ".mkv", ".avi", ".mov", ".m4v", ".webm")
ENERGY_WIDTH_PX = 160  # frames are compared at this width: motion, not sensor noise
SYNC_SECONDS = 60.0  # the offset is estimated on the first minute of a recording
# FFmpeg's decoding threads per video; unset or 0: FFmpeg's choice (one per core).  An archive's Dask workers set 1
# (fishnb.archive.WORKER_ENV): each worker process is one unit of parallelism.
THREADS_VARIABLE = "FISHNB_VIDEO_THREADS"


@dataclass(frozen=True)
class VideoInfo:
    """One video file as OpenCV's FFmpeg backend reads it: frame rate, number of frames, frame size (width, height)."""

    path: Path
    fps: float
    frames: int
    size: tuple[int, int]


def _capture(path):
    """``cv2.VideoCapture`` of ``path`` on the FFmpeg backend, with the decoding threads of :data:`THREADS_VARIABLE`."""
    import cv2

    threads = os.environ.get(THREADS_VARIABLE, "").strip()
    parameters = [cv2.CAP_PROP_N_THREADS, int(threads)] if threads.isdigit() and int(threads) > 0 else []
    return cv2.VideoCapture(str(path), cv2.CAP_FFMPEG, parameters)


def probe(path) -> VideoInfo:
    """Open ``path`` and read its frame rate, length and size; a missing or unreadable video is refused with the fix."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise FishnbInputError(f"{path}: no such video file; give the path of a recording (MP4, MKV, AVI, MOV)")
    capture = _capture(path)
    try:
        ok, frame = capture.read() if capture.isOpened() else (False, None)
        fps, frames = capture.get(cv2.CAP_PROP_FPS), int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        capture.release()
    if not ok or frame is None:
        raise FishnbInputError(f"{path}: not a video OpenCV can decode (corrupt, empty or an unknown codec); use the camera's original file")
    if not np.isfinite(fps) or fps <= 0 or frames < 1:
        raise FishnbInputError(f"{path}: the video has no frame rate or frame count ({fps} fps, {frames} frames); remux it (ffmpeg -i IN -c copy OUT.mkv)")
    return VideoInfo(path, float(fps), frames, (frame.shape[1], frame.shape[0]))


class _Reader:
    """Frames of one video by index: read on forwards (decoding every frame between), seeking only backwards or far ahead."""

    SEEK_AHEAD = 100  # frames: beyond this a seek is cheaper than decoding the frames between

    def __init__(self, path: Path):
        self.path, self.capture, self.position = path, None, 0
        self.lock = threading.Lock()

    def frame(self, index: int) -> np.ndarray:
        import cv2

        with self.lock:
            if self.capture is None:
                self.capture = _capture(self.path)
            if index < self.position or index - self.position > self.SEEK_AHEAD:
                self.capture.set(cv2.CAP_PROP_POS_FRAMES, index)
                self.position = index
            while self.position < index:
                if not self.capture.grab():
                    break
                self.position += 1
            ok, image = self.capture.read()
            self.position += 1
        if not ok or image is None:
            raise FishnbInputError(f"{self.path}: frame {index} cannot be decoded (the file ends early or is damaged); use the camera's original file")
        return image


_READERS: "OrderedDict[Path, _Reader]" = OrderedDict()
_READERS_LOCK = threading.Lock()


def _reader(path: Path) -> _Reader:
    """The process's reader of ``path`` (a few stay open, so that consecutive frames decode on from the last)."""
    with _READERS_LOCK:
        reader = _READERS.pop(path, None) or _Reader(path)
        _READERS[path] = reader
        while len(_READERS) > 8:
            _READERS.popitem(last=False)
        return reader


@dataclass(frozen=True)
class VideoFrame(StereoPair):
    """A stereo pair taken from a recording: left frame ``left_index`` of ``left``, right frame ``right_index`` of ``right``.

    With ``side_by_side``, ``left`` and ``right`` are the same file and the
    halves of its frame are the two cameras.
    """

    left_index: int = 0
    right_index: int = 0
    side_by_side: bool = False

    def read_images(self, rig) -> tuple[np.ndarray, np.ndarray]:
        if self.side_by_side:
            image = _reader(self.left).frame(self.left_index)
            half = image.shape[1] // 2
            return np.ascontiguousarray(image[:, :half]), np.ascontiguousarray(image[:, half:])
        return _reader(self.left).frame(self.left_index), _reader(self.right).frame(self.right_index)

    def identity(self) -> dict:
        return {**super().identity(), "video_frames": [self.left_index, self.right_index], "side_by_side": self.side_by_side}


@dataclass(frozen=True)
class Recording:
    """A checked stereo recording: its video(s), frame rate, the frames both cameras have, and the offset between them.

    Left frame ``i`` pairs with right frame ``i + offset_frames``.
    """

    name: str
    left: VideoInfo
    right: VideoInfo | None  # None: one side-by-side video
    offset_frames: int = 0
    offset_score: float = float("nan")  # correlation of the frame-change energies at the offset (nan: given, not estimated)
    session: str = ""
    clip: float = np.nan

    @property
    def fps(self) -> float:
        return self.left.fps

    def left_frames(self) -> range:
        """Left frame indices that have a right partner."""
        if self.right is None:
            return range(self.left.frames)
        first = max(0, -self.offset_frames)
        return range(first, max(first, min(self.left.frames, self.right.frames - self.offset_frames)))

    def pairs(self, every_s: float | None = None) -> list[VideoFrame]:
        """The sampled stereo pairs: every frame both cameras have, or one every ``every_s`` seconds (at least every frame)."""
        step = 1 if every_s is None else max(1, int(round(every_s * self.fps)))
        right = self.right.path if self.right is not None else self.left.path
        return [VideoFrame(f"{self.name}_f{index:06d}", self.left.path, right, self.session, self.clip, float(index), index / self.fps,
                           left_index=index, right_index=index + self.offset_frames, side_by_side=self.right is None)
                for index in self.left_frames()[::step]]


def _check_size(info: VideoInfo, rig, side: str | None) -> None:
    """A video's frames must have the rig's image size (both cameras side by side when ``side`` is None)."""
    if side is None:
        want = (rig.left.size[0] + rig.right.size[0], rig.left.size[1])
        what = "the rig's two cameras side by side"
    else:
        want, what = tuple(getattr(rig, side).size), f"the rig's {side} camera"
    if tuple(info.size) != tuple(int(v) for v in want):
        raise FishnbInputError(f"{info.path}: frames are {info.size[0]}x{info.size[1]} px but {what} is {want[0]}x{want[1]}; "
                               "use the rig calibrated for these videos (or the original, unscaled recording)")


def open_recording(left, right=None, rig=None, offset_frames: int | None = None, name: str | None = None, session: str = "",
                   clip: float = np.nan, max_offset_s: float = 2.0) -> Recording:
    """Open a recording: two videos ``left`` and ``right``, or one side-by-side video (``right=None``), checked against each other and the rig.

    Frame rates must agree within 0.1 %, the frame sizes must be the rig's,
    and the lengths may differ by the offset plus one second at most (more
    means two different recordings).  ``offset_frames`` None estimates the
    offset (:func:`estimate_offset`, up to ``max_offset_s`` either way).
    """
    left_info = probe(left)
    name = name or left_info.path.stem
    if right is None:
        if rig is not None:
            _check_size(left_info, rig, None)
        return Recording(name, left_info, None, 0, float("nan"), session, clip)
    right_info = probe(right)
    if left_info.path.resolve() == right_info.path.resolve():
        raise FishnbInputError(f"{right_info.path}: the same file as the left video; give the right camera's video (or --video V --side-by-side)")
    if abs(left_info.fps - right_info.fps) > 1e-3 * left_info.fps:
        raise FishnbInputError(f"{right_info.path}: {right_info.fps:g} fps but the left video {left_info.path} has {left_info.fps:g} fps; "
                               "record both cameras at one frame rate (or convert one: ffmpeg -i IN -r FPS OUT)")
    if rig is not None:
        _check_size(left_info, rig, "left")
        _check_size(right_info, rig, "right")
    score = float("nan")
    if offset_frames is None:
        offset_frames, score = estimate_offset(left_info.path, right_info.path, int(round(max_offset_s * left_info.fps)))
    if abs((right_info.frames - offset_frames) - left_info.frames) > abs(offset_frames) + int(np.ceil(left_info.fps)):
        raise FishnbInputError(f"{right_info.path}: {right_info.frames} frames but the left video {left_info.path} has {left_info.frames} "
                               f"(offset {offset_frames}): not one recording; give the two cameras' videos of the same recording")
    return Recording(name, left_info, right_info, int(offset_frames), score, session, clip)


def change_energy(path, max_frames: int) -> np.ndarray:
    """How much the picture changes between consecutive frames: mean |grey[i + 1] - grey[i]| at ENERGY_WIDTH_PX wide (one value per frame after the first)."""
    import cv2

    capture = _capture(path)
    energies, previous = [], None
    try:
        while len(energies) < max_frames:
            ok, image = capture.read()
            if not ok:
                break
            scale = ENERGY_WIDTH_PX / image.shape[1]
            grey = cv2.resize(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA).astype(np.float32)
            if previous is not None:
                energies.append(float(np.mean(np.abs(grey - previous))))
            previous = grey
    finally:
        capture.release()
    return np.asarray(energies)


def best_lag(energy_left: np.ndarray, energy_right: np.ndarray, max_lag: int) -> tuple[int, float]:
    """The lag ``k`` (|k| <= max_lag) maximising the cross-correlation of ``energy_left[i]`` with ``energy_right[i + k]``, and its value.

    Both series are standardised once (zero mean, unit variance) and the
    products summed over the frames both have at a lag are divided by the
    shorter length (the biased estimator), so that a lag with little overlap
    cannot win on a few coincidences; at least half of the shorter series
    must overlap.  Returns ``(0, nan)`` when either series does not change.
    """
    if energy_left.std() == 0 or energy_right.std() == 0:
        return 0, float("nan")
    a = (energy_left - energy_left.mean()) / energy_left.std()
    b = (energy_right - energy_right.mean()) / energy_right.std()
    length = min(len(a), len(b))
    best = (0, float("nan"))
    for lag in range(-max_lag, max_lag + 1):
        first, last = max(0, -lag), min(len(a), len(b) - lag)
        if last - first < max(3, length // 2):
            continue
        score = float(np.dot(a[first:last], b[first + lag:last + lag]) / length)
        if not score <= best[1]:  # also replaces the initial nan
            best = (lag, score)
    return best


def estimate_offset(left, right, max_lag: int) -> tuple[int, float]:
    """The frame offset between two videos of one recording (left frame ``i`` = right frame ``i + offset``) and its correlation score.

    Refused with the fix when the videos' pictures do not change enough to
    tell (a still scene): then the offset must be given.
    """
    fps = probe(left).fps
    frames = int(SYNC_SECONDS * fps) + 1
    lag, score = best_lag(change_energy(left, frames), change_energy(right, frames), max_lag)
    if not np.isfinite(score):
        raise FishnbInputError(f"{right}: too few or too still frames to find the offset to {left}; give it with --offset-frames K "
                               "(left frame i = right frame i + K)")
    return lag, score


__all__ = ["VIDEO_SUFFIXES", "Recording", "VideoFrame", "VideoInfo", "best_lag", "change_energy", "estimate_offset", "open_recording", "probe"]
