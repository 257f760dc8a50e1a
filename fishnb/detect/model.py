"""An ONNX YOLO-pose model with fishnb's quality head, opened with onnxruntime.

The model's single output is ``(B, 4 + nc + 3 nk [+ 3], anchors)`` per anchor:
box centre-x, centre-y, width, height in network-input pixels, ``nc`` sigmoid
class scores, ``nk`` keypoints as (x, y, visibility-probability), and with
fishnb's quality head (paper Sec. 3.1: two 3x3 conv + SiLU, a 1x1 conv to three
channels) the softmax probabilities of ``low, medium, high`` as the last three
channels.  The metadata written at export says which: ultralytics' keys
(``imgsz``, ``names``, ``kpt_shape``, ``kpt_names``, ``stride``) and fishnb's
(``fishnb_keypoints``, ``fishnb_quality_classes``).
"""

import ast
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

from fishnb.errors import FishnbInputError
from fishnb.keypoints import KEYPOINTS, QUALITY_CLASSES
from fishnb.resources import MODELS

METADATA_KEYPOINTS = "fishnb_keypoints"
METADATA_QUALITY = "fishnb_quality_classes"
SHIPPED_MODEL = MODELS / "fishnb-yolo11n-pose-quality.onnx"
FOLDER_DETECTOR = "detector.onnx"  # the detector of a model folder (``fishnb train``), beside its keypoint stage


@dataclass(frozen=True)
class DetectorModel:
    """An opened model and what its output channels mean.

    ``quality_classes`` is empty for a model without a quality head that the
    caller chose to run anyway (every detection then has quality ``unknown``).
    """

    session: ort.InferenceSession
    path: Path
    input_name: str
    input_size: tuple[int, int]  # (width, height)
    class_names: tuple[str, ...]
    keypoints: tuple[str, ...]
    quality_classes: tuple[str, ...]
    fixed_batch: int | None = None  # the batch size of a model exported without a dynamic batch axis
    stride: int | None = None  # largest stride, when the input height and width are dynamic (else None)

    @property
    def n_channels(self) -> int:
        return 4 + len(self.class_names) + 3 * len(self.keypoints) + len(self.quality_classes)

    @property
    def has_quality(self) -> bool:
        return bool(self.quality_classes)

    @property
    def providers(self) -> list[str]:
        return self.session.get_providers()


def default_providers() -> list[str]:
    """The installed GPU execution providers of onnxruntime (CUDA, ROCm, CoreML, DirectML), then the CPU.

    The CUDA provider comes with the ``onnxruntime-gpu`` package, which
    replaces ``onnxruntime`` (the same ``onnxruntime`` module: uninstall one
    before installing the other, never both).  TensorRT is left out: it
    compiles an engine on first use (minutes); pass it explicitly to use it.
    """
    preferred = ("CUDAExecutionProvider", "ROCMExecutionProvider", "CoreMLExecutionProvider", "DmlExecutionProvider")
    available = ort.get_available_providers()
    return [p for p in preferred if p in available] + ["CPUExecutionProvider"]


def load_detector(
    path: str | Path | None = None,
    providers: list[str] | None = None,
    allow_without_quality: bool = False,
    threads: int | None = None,
) -> DetectorModel:
    """Open an ONNX model and check that it detects fish with fishnb's keypoints and quality head.

    ``path`` defaults to the shipped model (``data/models/``); a model folder
    (``fishnb train``'s ``OUT/model``) gives its ``detector.onnx``.  A model with
    other keypoints is refused; a model without the quality head is refused
    unless ``allow_without_quality`` (its detections get quality ``unknown``).
    ``providers`` defaults to :func:`default_providers`; ``threads`` caps the
    CPU threads (onnxruntime's default: all cores).
    """
    path = Path(path) if path is not None else SHIPPED_MODEL
    if path.is_dir():  # a model folder, as fishnb train writes it
        path = path / FOLDER_DETECTOR
    if not path.is_file():
        hint = " (the shipped model is missing: pass --model)" if path == SHIPPED_MODEL else ""
        raise FishnbInputError(f"{path}: no such model file{hint}")
    session = open_session(path, providers, threads)
    meta = session.get_modelmeta().custom_metadata_map
    inputs, outputs = session.get_inputs(), session.get_outputs()
    if len(inputs) != 1 or len(outputs) != 1 or len(outputs[0].shape) != 3:
        raise FishnbInputError(
            f"{path}: expected one image input and one (batch, channels, anchors) output, as YOLO-pose exports without "
            f"NMS have; found inputs {[i.shape for i in inputs]} and outputs {[o.shape for o in outputs]}"
        )
    class_names = _class_names(meta, path)
    keypoints = _keypoint_names(meta, path)
    channels = outputs[0].shape[1]
    plain = 4 + len(class_names) + 3 * len(keypoints)
    if channels == plain + len(QUALITY_CLASSES) and _quality_classes(meta, path) == QUALITY_CLASSES:
        quality = QUALITY_CLASSES
    elif channels == plain and allow_without_quality:
        quality = ()
    elif channels == plain:
        raise FishnbInputError(
            f"{path}: this model has no quality head ({channels} output channels = 4 box + {len(class_names)} class "
            f"+ 3 x {len(keypoints)} keypoint); train one with `python -m fishnb.train`, or run it with quality "
            "unknown (allow_without_quality=True, `fishnb detect --without-quality`)"
        )
    else:
        raise FishnbInputError(
            f"{path}: {channels} output channels do not match 4 box + {len(class_names)} class + 3 x {len(keypoints)} "
            f"keypoint (+ 3 quality) channels; was it exported with extra heads or end-to-end NMS?"
        )
    batch, height, width = inputs[0].shape[0], *inputs[0].shape[2:]
    dynamic_size = not (isinstance(height, int) and isinstance(width, int))
    return DetectorModel(
        session, path, inputs[0].name, _input_size(meta, inputs[0], path), class_names, keypoints, quality,
        batch if isinstance(batch, int) else None, int(_literal(meta, "stride", path) or 32) if dynamic_size else None,
    )


def open_session(path: Path, providers: list[str] | None = None, threads: int | None = None) -> ort.InferenceSession:
    """An onnxruntime session of ``path`` (providers default to :func:`default_providers`; ``threads`` caps the CPU threads)."""
    options = ort.SessionOptions()
    if threads:
        options.intra_op_num_threads = threads
    # Idle threads sleep instead of spinning between operators: the same speed alone, and the CPU they would burn
    # goes to the other lanes' pairs meanwhile (fishnb.lanes).
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        return ort.InferenceSession(str(path), options, providers=providers or default_providers())
    except Exception as err:  # onnxruntime raises its own exception types for unreadable graphs
        raise FishnbInputError(f"{path}: onnxruntime cannot open this model ({err})") from None


def _literal(meta: dict, key: str, path: Path):
    """A metadata value: fishnb writes JSON, ultralytics writes Python literals; anything else names the file and key."""
    text = meta.get(key)
    if text is None:
        return None
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        pass
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        raise FishnbInputError(f"{path}: the model metadata {key!r} is neither JSON nor a Python literal ({text[:60]!r}); export the model again") from None


def _class_names(meta: dict, path: Path) -> tuple[str, ...]:
    names = _literal(meta, "names", path)
    if not names:
        raise FishnbInputError(f"{path}: the model metadata has no class names ('names'); export it with ultralytics")
    return tuple(str(names[k]) for k in sorted(names, key=int)) if isinstance(names, dict) else tuple(map(str, names))


def _keypoint_names(meta: dict, path: Path) -> tuple[str, ...]:
    names = _literal(meta, METADATA_KEYPOINTS, path)
    if names is None:
        per_class = _literal(meta, "kpt_names", path) or {}
        names = next(iter(per_class.values()), None) if isinstance(per_class, dict) else per_class
    shape = _literal(meta, "kpt_shape", path)
    if names is None:
        raise FishnbInputError(
            f"{path}: the model metadata names no keypoints (kpt_shape {shape}); fishnb needs {', '.join(KEYPOINTS)} "
            "(train with a dataset yaml that has kpt_names, or with `python -m fishnb.train`)"
        )
    names = tuple(map(str, names))
    if names != KEYPOINTS or (shape is not None and list(shape) != [len(KEYPOINTS), 3]):
        raise FishnbInputError(
            f"{path}: the model predicts keypoints {', '.join(names)} (kpt_shape {shape}); fishnb needs "
            f"{', '.join(KEYPOINTS)} in this order, each with x, y, visibility"
        )
    return names


def _quality_classes(meta: dict, path: Path) -> tuple[str, ...] | None:
    classes = _literal(meta, METADATA_QUALITY, path)
    return tuple(classes) if classes is not None else None


def _input_size(meta: dict, model_input, path: Path) -> tuple[int, int]:
    """``(width, height)`` from the metadata ``imgsz`` (``[h, w]``), else the static input shape."""
    imgsz = _literal(meta, "imgsz", path)
    if imgsz is not None:
        h, w = (imgsz, imgsz) if isinstance(imgsz, int) else imgsz
        return int(w), int(h)
    h, w = model_input.shape[2:]
    if not (isinstance(h, int) and isinstance(w, int)):
        raise FishnbInputError(f"{path}: the model has a dynamic input size and no 'imgsz' metadata")
    return w, h


def on_gpu(session: ort.InferenceSession) -> bool:
    """Whether onnxruntime runs ``session`` on an accelerator (its first provider is not the CPU's)."""
    return session.get_providers()[0] != "CPUExecutionProvider"


def run_session(session: ort.InferenceSession, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
    """All outputs of ``session`` for numpy ``feeds``.

    On an accelerator the call goes through onnxruntime's I/O binding: each
    input is copied from its numpy array to the device once, and each
    output comes back in one copy, into a numpy array.
    """
    if not on_gpu(session):
        return session.run(None, feeds)
    binding = session.io_binding()
    for name, array in feeds.items():
        binding.bind_cpu_input(name, np.ascontiguousarray(array))
    for output in session.get_outputs():
        binding.bind_output(output.name)
    session.run_with_iobinding(binding)
    return binding.copy_outputs_to_cpu()


def single_threaded(session: ort.InferenceSession) -> bool:
    """Whether ``session`` runs on one CPU thread, as in a lane of :mod:`fishnb.lanes`."""
    return not on_gpu(session) and session.get_session_options().intra_op_num_threads == 1


def run_in_chunks(session: ort.InferenceSession, name: str, batch: np.ndarray, chunk: int) -> list[np.ndarray]:
    """:func:`run_session` on the one input ``name``, ``chunk`` items of ``batch`` at a time, each output concatenated again.

    On one CPU thread small batches run faster than large ones (their
    activations stay in the caches): the detector takes 7 % less time for
    two images one by one than as a batch of two, the keypoint stage 8 %
    less for 84 crops 16 at a time than at once (on two threads, where each
    thread's share of a batch is smaller anyway, batches of two are faster).
    """
    if len(batch) <= chunk:
        return run_session(session, {name: batch})
    parts = [run_session(session, {name: batch[start : start + chunk]}) for start in range(0, len(batch), chunk)]
    return [np.concatenate(outputs) for outputs in zip(*parts)]


def run_network(model: DetectorModel, blob: np.ndarray) -> np.ndarray:
    """The raw ``(B, channels, anchors)`` float32 output for a ``(B, 3, H, W)`` input (image by image on one CPU thread)."""
    chunk = 1 if model.fixed_batch is None and single_threaded(model.session) else len(blob)
    return run_in_chunks(model.session, model.input_name, blob, max(chunk, 1))[0]
