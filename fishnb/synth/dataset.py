"""Write a synthetic aquarium dataset (the layout of ``data/README.md``).

A dataset is a population of fish filmed in dated sessions; each session
holds clips of consecutive frames (``frames`` per clip at ``fps``) in which the
tank (plants, light, camera settings) stays and the fish swim; a new clip
draws a new tank and puts the fish anew.  ``time_s`` counts seconds within a
session: frames of a clip are ``1 / fps`` apart, clips ``CLIP_GAP_S`` apart.
Every clip has its own random stream (seed, session, clip), so a dataset does
not depend on the order clips are rendered in: one process (images encoded
on a background thread while the next pair renders) or several worker
processes, each rendering whole clips, give the same files.
"""

import contextlib
import json
import os
import queue
import sys
import threading
import types
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from fishnb import __version__, compilation_cache, output
from fishnb.errors import FishnbInputError
from fishnb.formats.rig_file import save_rig
from fishnb.formats.yolo import label_line
from fishnb.keypoints import CAUDAL, KEYPOINTS, MOUTH, QUALITY_CLASSES, axis_angle_deg, fish_length
from fishnb.rig import StereoRig
from fishnb.synth import labels, quality, render, sensor, swim
from fishnb.synth.fish import FishLook, random_height, random_look
from fishnb.synth.pair import SIDES, Clip, make_clip, render_pair
from fishnb.synth.population import GrowthModel, draw_population, population_table, session_dates, session_days, von_bertalanffy
from fishnb.synth.rig import SENSOR_SIZE, random_rig, scaled_rig
from fishnb.synth.tank import SCENES
from fishnb.synth.textures import TextureBank
from fishnb.timing import StageTimer

GENERATOR_VERSION = 1
CLIP_GAP_S = 60.0  # session time between the end of one clip and the start of the next
IMAGE_FORMATS = ("png", "jpg")
TRUTH_COLUMNS = (
    "pair", "session", "clip", "frame", "time_s", "fish", "keypoint", "x", "y", "z",
    "u_left", "v_left", "u_right", "v_right", "visible_left", "visible_right", "inside_left", "inside_right",
    "quality_left", "quality_right", "length_mm", "body_length_mm", "dir_x", "dir_y", "dir_z", "speed_mm_s", "axis_angle_deg",
    "blur_px_left", "blur_px_right", "defocus_px_left", "defocus_px_right", "contrast_left", "contrast_right",
    "occluded_left", "occluded_right", "outside_left", "outside_right",
    "x1_left", "y1_left", "x2_left", "y2_left", "x1_right", "y1_right", "x2_right", "y2_right",
)


@dataclass(frozen=True)
class SynthOptions:
    """What to generate (the ``fishnb synth`` options)."""

    scene: str = "noBG"
    pairs: int = 4
    seed: int = 0
    sessions: int = 1
    days_between: float = 14.0
    start_date: str = "2025-03-03"
    frames: int = 1  # consecutive frames per clip
    fps: float = 4.0
    fish: tuple[int, int] = (30, 70)  # fish placed in view of the cameras per clip (min, max); ~80 % end up labelled
    population: int = 0  # fish in the tank; 0 = max(60, 1.5 x fish max)
    image_format: str = "png"
    jpeg_quality: int = 92
    growth: GrowthModel = field(default_factory=GrowthModel)

    def check(self) -> "SynthOptions":
        if self.scene not in SCENES:
            raise FishnbInputError(f"--scene must be one of {', '.join(SCENES)}, not {self.scene!r}")
        if self.image_format not in IMAGE_FORMATS:
            raise FishnbInputError(f"--image-format must be png or jpg, not {self.image_format!r}")
        if self.pairs < 1 or self.sessions < 1 or self.frames < 1:
            raise FishnbInputError("--pairs, --sessions and --frames must be at least 1")
        if self.pairs < self.sessions:
            raise FishnbInputError(f"--pairs ({self.pairs}) must be at least --sessions ({self.sessions}): every session needs a pair")
        if not (1 <= self.fish[0] <= self.fish[1]):
            raise FishnbInputError(f"--fish MIN,MAX needs 1 <= MIN <= MAX, got {self.fish[0]},{self.fish[1]}")
        if self.fps <= 0 or self.days_between < 0:
            raise FishnbInputError("--fps must be positive and --days-between not negative")
        try:
            session_dates(self.start_date, np.zeros(1))
        except ValueError:
            raise FishnbInputError(f"--start-date must be an ISO date (YYYY-MM-DD), not {self.start_date!r}") from None
        return self

    @property
    def population_size(self) -> int:
        return self.population or max(60, int(np.ceil(1.5 * self.fish[1])))


def dataset_files(options: SynthOptions) -> list[str]:
    """Every file of a dataset (paths relative to its folder), known before anything is rendered."""
    names = [pair_name(*pair) for pair in _plan(options)]
    files = ["rig.json", "dataset.yaml", "population.csv", "truth.csv", "meta.json"]
    for side in SIDES:
        files += [f"images/{side}/{name}.{options.image_format}" for name in names]
        files += [f"labels/{side}/{name}{suffix}" for name in names for suffix in (".txt", ".quality")]
    return files


def synth_provenance(options: SynthOptions, rig: StereoRig | None, size) -> output.Provenance:
    """What makes a dataset of :func:`synthesize`: its options, the rig (by content) and the image size."""
    from fishnb.rig import rig_to_dict

    settings = {"options": asdict(options), "rig": rig_to_dict(rig) if rig is not None else None, "size": size}
    return output.Provenance("fishnb.synth.synthesize", settings)


def adopt_legacy_dataset(out: Path) -> None:
    """Give a dataset written before fishnb recorded its outputs a record of its files, from its ``meta.json``.

    Such a dataset then counts as fishnb's: ``--overwrite`` replaces exactly
    the files its ``meta.json`` says were written, and nothing else.
    """
    meta_path = out / "meta.json"
    if (out / output.MANIFEST_NAME).exists() or not meta_path.is_file():
        return
    try:
        meta = json.loads(meta_path.read_text())
        options = SynthOptions(**{**meta["options"], "fish": tuple(meta["options"]["fish"])})
    except (OSError, ValueError, TypeError, KeyError):
        return
    if meta.get("generator") != "fishnb.synth":
        return
    record = {**output.Provenance("fishnb synth (a dataset from before output records)").record(), "complete": True,
              "files": [name for name in dataset_files(options) if (out / name).is_file()]}
    output.write_json(out / output.MANIFEST_NAME, record)


def _make_folders(out: Path) -> None:
    for kind in ("images", "labels"):
        for side in SIDES:
            (out / kind / side).mkdir(parents=True, exist_ok=True)


def image_params(options: SynthOptions) -> list[int]:
    """OpenCV's ``imwrite`` parameters of the dataset's images."""
    if options.image_format == "jpg":
        return [cv2.IMWRITE_JPEG_QUALITY, options.jpeg_quality]
    # Huffman-only PNG: noisy images gain nothing from LZ77 matching, which costs most of the time.  One row
    # filter (Average) instead of libpng's per-row choice of five halves the encoding time for files as small.
    return [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_AVG]


def _write_image(path: Path, image: np.ndarray, params: list[int]) -> None:
    with output.atomic_path(path) as temp:
        if not cv2.imwrite(str(temp), cv2.cvtColor(image, cv2.COLOR_RGB2BGR), params):
            raise OSError(f"OpenCV could not write {path}")


class _Writer:
    """Encodes and writes images on a background thread (OpenCV releases the GIL while encoding)."""

    def __init__(self, params: list[int]):
        self.params = params
        self.jobs: queue.Queue = queue.Queue(maxsize=4)
        self.error: Exception | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while (job := self.jobs.get()) is not None:
            try:
                _write_image(*job, self.params)
            except Exception as err:  # reported by put()/close() in the main thread
                self.error = err

    def put(self, path: Path, image: np.ndarray) -> None:
        if self.error:
            raise FishnbInputError(f"writing images failed: {self.error}")
        self.jobs.put((path, image))

    def close(self) -> None:
        self.jobs.put(None)
        self.thread.join()
        if self.error:
            raise FishnbInputError(f"writing images failed: {self.error}")


def _plan(options: SynthOptions):
    """``(session, clip, frame)`` of every pair: pairs split evenly over sessions, clips of ``frames``."""
    base, extra = divmod(options.pairs, options.sessions)
    plan = []
    for session in range(options.sessions):
        count = base + (session < extra)
        plan += [(session, i // options.frames, i % options.frames) for i in range(count)]
    return plan


def pair_name(session: int, clip: int, frame: int) -> str:
    return f"s{session:02d}_c{clip:04d}_f{frame:02d}"


def _truth_rows(name, session_date, clip, frame, time_s, result, fish_ids, body_lengths, rig) -> pd.DataFrame:
    """Long truth table of one pair: one row per fish in view and keypoint."""
    n = len(fish_ids)
    left, right = result.truth["left"], result.truth["right"]
    shown = [i for i in range(n) if left[i].inside.any() or right[i].inside.any() or left[i].labelled or right[i].labelled]
    if not shown:
        return pd.DataFrame(columns=TRUTH_COLUMNS)
    kp = result.keypoints[shown]
    axis = kp[:, MOUTH] - kp[:, CAUDAL]
    length = fish_length(kp)
    direction = axis / length[:, None]
    angle = axis_angle_deg(axis, np.asarray(rig.left.optical_axis_world))
    speed = np.linalg.norm(result.velocity[shown], axis=1)
    repeat = lambda values: np.repeat(np.asarray(values), len(KEYPOINTS))
    table = {
        "pair": name, "session": session_date, "clip": clip, "frame": frame, "time_s": time_s,
        "fish": repeat([fish_ids[i] for i in shown]), "keypoint": np.tile(KEYPOINTS, len(shown)),
        "x": kp[..., 0].ravel(), "y": kp[..., 1].ravel(), "z": kp[..., 2].ravel(),
    }
    for side, truths in (("left", left), ("right", right)):
        t = [truths[i] for i in shown]
        uv = np.stack([f.uv_px for f in t])
        table[f"u_{side}"], table[f"v_{side}"] = uv[..., 0].ravel(), uv[..., 1].ravel()
        table[f"visible_{side}"] = np.stack([f.visible for f in t]).ravel().astype(int)
        table[f"inside_{side}"] = np.stack([f.inside for f in t]).ravel().astype(int)
        table[f"quality_{side}"] = repeat([QUALITY_CLASSES[f.quality] if f.labelled else "" for f in t])
    table.update({
        "length_mm": repeat(length), "body_length_mm": repeat(body_lengths[shown]),
        "dir_x": repeat(direction[:, 0]), "dir_y": repeat(direction[:, 1]), "dir_z": repeat(direction[:, 2]),
        "speed_mm_s": repeat(speed), "axis_angle_deg": repeat(angle),
    })
    for column, attribute in (("blur_px", "blur_px"), ("defocus_px", "defocus_px"), ("contrast", "contrast"), ("occluded", "occluded_fraction"), ("outside", "outside_fraction")):
        for side, truths in (("left", left), ("right", right)):
            table[f"{column}_{side}"] = repeat([getattr(truths[i], attribute) for i in shown])
    for side, truths in (("left", left), ("right", right)):
        boxes = np.stack([truths[i].box for i in shown])
        for j, corner in enumerate(("x1", "y1", "x2", "y2")):
            table[f"{corner}_{side}"] = repeat(boxes[:, j])
    return pd.DataFrame(table, columns=TRUTH_COLUMNS).round(4)


def _label_files(out: Path, name: str, result, fish_ids, sizes) -> dict:
    counts = {}
    for side in SIDES:
        lines, qualities = [], []
        for i, t in enumerate(result.truth[side]):
            if not t.labelled:
                continue
            state = np.where(~t.inside, 0, np.where(t.visible, 2, 1))
            lines.append(label_line(t.box, t.uv_px, state, sizes[side]))
            qualities.append((t.quality, fish_ids[i]))
        labels.write_labels(out / "labels" / side / f"{name}.txt", lines, qualities)
        counts[side] = len(lines)
    return counts


class _Population:
    """Fish of the tank: growth parameters, looks and body shapes, fixed over all sessions."""

    def __init__(self, rng: np.random.Generator, options: SynthOptions):
        self.days = session_days(options.sessions, options.days_between)
        self.dates = session_dates(options.start_date, self.days)
        self.table = draw_population(rng, options.population_size, options.growth, self.days)
        self.ids = self.table["fish"].to_numpy()
        first = self.lengths(0)
        self.look = random_look(rng, first)
        self.height = random_height(rng, first)

    def lengths(self, session: int) -> np.ndarray:
        t = self.table
        return von_bertalanffy(self.days[session], t.L_inf_mm.to_numpy(), t.k_per_day.to_numpy(), t.t0_day.to_numpy())

    def look_of(self, index: np.ndarray) -> FishLook:
        return FishLook(*(np.asarray(part)[index] for part in self.look))


class _ClipRenderer:
    """Renders whole clips and writes their images and label files; one per process."""

    def __init__(self, out: Path, options: SynthOptions, rig_json: dict, population: "_Population", writer: "_Writer | None"):
        from fishnb.rig import rig_from_dict

        self.out, self.options, self.population, self.writer = out, options, population, writer
        self.rig = rig_from_dict(rig_json)
        self.views = {side: render.make_view(self.rig, side) for side in SIDES}
        self.bank = texture_bank(options.seed, self.rig.left.size[0])
        self.noise = sensor.NoiseBank(options.seed, self.rig.left.size)
        self.params = image_params(options)

    def __call__(self, task: tuple[int, int, int]) -> tuple[list, dict]:
        """Render clip ``(session, clip, frames)``: per pair ``(name, truth rows, pair meta)``, and stage timings."""
        session, clip_index, frames = task
        options, population, timer = self.options, self.population, StageTimer()
        with timer.stage("synth/scene"):
            clip_rng = np.random.default_rng([options.seed, 3, session, clip_index])
            clip = make_clip(clip_rng, self.rig, self.views, options.scene, self.bank)
            swimmers, look = _place(clip_rng, clip, population, session, options)
        done = []
        for frame in range(frames):
            rng = np.random.default_rng([options.seed, 2, session, clip_index, frame])
            if frame:
                with timer.stage("synth/scene"):
                    swimmers = swim.step(rng, swimmers, clip.tank, 1.0 / options.fps)
            with timer.stage("synth/render"):
                result = render_pair(clip, swimmers, look, rng, self.noise)
            name = pair_name(session, clip_index, frame)
            with timer.stage("synth/write"):
                for side in SIDES:
                    path = self.out / "images" / side / f"{name}.{options.image_format}"
                    if self.writer is not None:
                        self.writer.put(path, result.images[side])
                    else:
                        _write_image(path, result.images[side], self.params)
            with timer.stage("synth/tables"):
                ids = population.ids[swimmers.fish]
                time_s = clip_index * (options.frames / options.fps + CLIP_GAP_S) + frame / options.fps
                counts = _label_files(self.out, name, result, ids, {side: self.views[side].size for side in SIDES})
                rows = _truth_rows(name, population.dates[session], clip_index, frame, time_s, result, ids, swimmers.length_mm, self.rig)
            done.append((name, rows, _pair_meta(name, session, population, clip_index, frame, time_s, clip, counts)))
        return done, {name: (timer.seconds[name], timer.calls[name]) for name in timer.seconds}


_WORKER: "_ClipRenderer | None" = None


# Worker processes are the parallelism: each runs single-threaded OpenCV and XLA.
_WORKER_ENV = {"XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1", "OMP_NUM_THREADS": "1"}


@contextlib.contextmanager
def _worker_start():
    """While worker processes start: their environment, and no re-import of the caller's ``__main__``.

    A spawned process normally re-runs the parent's main module; workers need
    nothing from it (they import this module), and hiding it keeps scripts
    without an ``if __name__ == "__main__"`` guard and ``python -m fishnb``
    from starting themselves again.
    """
    saved = {key: os.environ.get(key) for key in _WORKER_ENV}
    main = sys.modules.get("__main__")
    os.environ.update(_WORKER_ENV)
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        sys.modules["__main__"] = main
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _start_worker(out, options, rig_json, population, textures, jax_cache) -> None:
    global _WORKER
    cv2.setNumThreads(1)
    if jax_cache:  # the parent's compilation cache: workers load the geometry compiled once, not compile it each
        compilation_cache.enable(jax_cache)
    _WORKER = _ClipRenderer(out, options, rig_json, population, writer=None)
    _WORKER.bank.adopt(textures)


def _work(task):
    return _WORKER(task)


def _clips(options: SynthOptions) -> list[tuple[int, int, int]]:
    """``(session, clip, frames)`` for every clip, in order."""
    counts: dict = {}
    for session, clip, _ in _plan(options):
        counts[(session, clip)] = counts.get((session, clip), 0) + 1
    return [(session, clip, frames) for (session, clip), frames in counts.items()]


def default_workers(options: SynthOptions) -> int:
    """Processes to render with: one for a few pairs (start-up dominates), else up to two per machine."""
    return 1 if options.pairs < 8 else max(1, min(2, os.cpu_count() or 1))


def synthesize(
    out: str | Path,
    options: SynthOptions,
    rig: StereoRig | None = None,
    size=None,
    overwrite: bool = False,
    progress: bool = True,
    timer: StageTimer | None = None,
    workers: int | None = None,
    provenance: output.Provenance | None = None,
) -> dict:
    """Render a dataset into ``out``; returns its statistics (also written to ``meta.json``).

    ``rig`` defaults to a random rig of the paper's family drawn from the
    seed; ``size = (width, height)`` resamples its sensors (same field of
    view).  ``workers`` processes render clips in parallel (default
    :func:`default_workers`); the dataset does not depend on it.  ``timer``
    collects the time of each stage (``synth/scene``, ``synth/render``,
    ``synth/tables``, ``synth/write``; summed over workers).  ``out`` is
    claimed by :func:`fishnb.output.claim` with ``provenance`` (default
    :func:`synth_provenance`): a dataset of other settings there is
    replaced only with ``overwrite``, and then only its own files.
    """
    options = options.check()
    if rig is not None and (rig.port_left is None or rig.port_right is None):
        raise FishnbInputError("the rig has no glass port: the synthetic aquarium renders through the tank's glass")
    adopt_legacy_dataset(Path(out))
    with output.claim(out, provenance or synth_provenance(options, rig, size), folder=True, overwrite=overwrite) as target:
        target.plan(dataset_files(options))
        _make_folders(target.path)
        return _render_dataset(target.path, options, rig, size, progress, timer or StageTimer(), workers)


def _render_dataset(out: Path, options: SynthOptions, rig: StereoRig | None, size, progress: bool, timer: StageTimer, workers: int | None) -> dict:
    from tqdm.auto import tqdm

    from fishnb.rig import rig_to_dict

    if rig is None:
        rig = random_rig(np.random.default_rng([options.seed, 0]))
    if size is not None:
        rig = scaled_rig(rig, size)
    rig = rig.with_extra(synthetic={"scene": options.scene, "seed": options.seed})
    save_rig(rig, out / "rig.json")
    output.write_text(out / "dataset.yaml", labels.dataset_yaml(options.scene, options.seed))
    population = _Population(np.random.default_rng([options.seed, 1]), options)
    output.write_table(population_table(population.table, population.days, population.dates).round(9), out / "population.csv")
    workers = workers or default_workers(options)
    setup = (out, options, rig_to_dict(rig), population)
    pairs_meta, first = [], True
    bar = tqdm(total=options.pairs, desc=f"synth {options.scene}", unit="pair", disable=not progress)
    pool = writer = None
    # truth.csv grows in a temporary file and appears, complete, at the end.
    with output.atomic_path(out / "truth.csv") as truth_path:
        try:
            if workers > 1:
                import multiprocessing
                from concurrent.futures import ProcessPoolExecutor

                # Textures are made once here and handed to every worker.
                textures = texture_bank(options.seed, rig.left.size[0]).fill(SCENES[options.scene].textures).textures()
                with _worker_start():
                    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"), initializer=_start_worker, initargs=(*setup, textures, compilation_cache.active()))
                    results = pool.map(_work, _clips(options))
            else:
                writer = _Writer(image_params(options))
                results = map(_ClipRenderer(*setup, writer=writer), _clips(options))
            for done, seconds in results:
                for name, (value, calls) in seconds.items():
                    timer.add(name, value, calls)
                for _, rows, meta in done:
                    rows.to_csv(truth_path, mode="w" if first else "a", header=first, index=False)
                    first = False
                    pairs_meta.append(meta)
                bar.update(len(done))
        finally:
            bar.close()
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
            if writer is not None:
                with timer.stage("synth/write"):
                    writer.close()
    truth = pd.read_csv(out / "truth.csv", keep_default_na=False, na_values=[""])
    stats = statistics(truth)
    output.write_json(out / "meta.json", _meta(options, rig, population, pairs_meta, stats), indent=1)
    return stats


def texture_bank(seed: int, width_px: int) -> TextureBank:
    """The process-wide texture bank for images ``width_px`` wide (texels scale with the resolution)."""
    return TextureBank.shared(seed, texel_mm=0.35 * SENSOR_SIZE[0] / width_px, size=max(64, int(1600 * width_px / SENSOR_SIZE[0])))


def _place(rng, clip: Clip, population: _Population, session: int, options: SynthOptions):
    count = min(int(rng.integers(options.fish[0], options.fish[1] + 1)), len(population.ids))
    chosen = rng.choice(len(population.ids), count, replace=False)
    lengths = population.lengths(session)[chosen]
    swimmers = swim.place(rng, clip.tank, list(clip.views.values()), chosen, lengths, population.height[chosen])
    return swimmers, population.look_of(swimmers.fish)


def _pair_meta(name, session, population, clip_index, frame, time_s, clip: Clip, counts) -> dict:
    tank = clip.tank
    return {
        "pair": name, "session": population.dates[session], "session_index": session, "day": float(population.days[session]),
        "clip": clip_index, "frame": frame, "time_s": time_s, "fish_left": counts["left"], "fish_right": counts["right"],
        "exposure_ms": round(tank.optics.exposure_ms, 3), "f_number": _json_number(tank.optics.f_number, 2),
        "focus_depth_mm": round(tank.optics.focus_depth_mm, 1), "back_wall_mm": round(tank.back_mm, 1),
        "haze_per_mm": round(tank.lighting.haze_per_mm, 6),
    }


def _json_number(value: float, digits: int) -> float | None:
    """``value`` rounded, or None where it is infinite (JSON has no infinity; the pinhole of scene ``plain``)."""
    return round(value, digits) if np.isfinite(value) else None


def _meta(options: SynthOptions, rig: StereoRig, population: _Population, pairs_meta, stats) -> dict:
    sessions = []
    for index, (day, when) in enumerate(zip(population.days, population.dates)):
        lengths = population.lengths(index)
        sessions.append({
            "session": when, "index": index, "day": float(day), "pairs": sum(p["session_index"] == index for p in pairs_meta),
            "population_median_length_mm": round(float(np.median(lengths)), 4), "population_mean_length_mm": round(float(np.mean(lengths)), 4),
        })
    option_values = asdict(replace(options, growth=GrowthModel()))
    option_values.pop("growth")
    return {
        "generator": "fishnb.synth", "generator_version": GENERATOR_VERSION, "fishnb_version": __version__,
        "scene": options.scene, "seed": options.seed, "options": option_values,
        "image_size": list(rig.left.size), "image_format": options.image_format,
        "keypoints": list(KEYPOINTS), "quality_classes": list(QUALITY_CLASSES),
        "growth": {"model": "von_bertalanffy", "time": "days since the first session", **options.growth.as_dict(), "population_size": options.population_size},
        "sessions": sessions,
        "quality_rule": {
            "contrast": [quality.CONTRAST_LOW, quality.CONTRAST_HIGH], "smear_relative": [quality.SMEAR_LOW, quality.SMEAR_HIGH],
            "length_px": [quality.LENGTH_LOW_PX, quality.LENGTH_HIGH_PX], "hidden": [quality.HIDDEN_LOW, quality.HIDDEN_HIGH],
            "reference_width_px": quality.REFERENCE_WIDTH_PX,
        },
        "statistics": stats,
        "pairs": pairs_meta,
    }


def statistics(truth: pd.DataFrame) -> dict:
    """Summary of a truth table: fish per image, quality mix, blur, sizes, keypoint visibility."""
    fish = truth.drop_duplicates(["pair", "fish"])
    out = {"pairs": int(truth["pair"].nunique()), "fish_rows": int(len(fish))}
    for side in SIDES:
        labelled = fish[fish[f"quality_{side}"].notna() & (fish[f"quality_{side}"] != "")]
        per_image = labelled.groupby("pair").size().reindex(truth["pair"].unique(), fill_value=0)
        mix = labelled[f"quality_{side}"].value_counts(normalize=True)
        kp = truth[truth.set_index(["pair", "fish"]).index.isin(labelled.set_index(["pair", "fish"]).index)]
        width = (labelled[f"x2_{side}"] - labelled[f"x1_{side}"]).clip(lower=0)
        height = (labelled[f"y2_{side}"] - labelled[f"y1_{side}"]).clip(lower=0)
        out[side] = {
            "fish_per_image": {"mean": round(float(per_image.mean()), 2), "min": int(per_image.min()), "max": int(per_image.max())},
            "quality_mix": {q: round(float(mix.get(q, 0.0)), 3) for q in QUALITY_CLASSES},
            "blur_px": _quantiles(labelled[f"blur_px_{side}"]),
            "defocus_px": _quantiles(labelled[f"defocus_px_{side}"]),
            "contrast": _quantiles(labelled[f"contrast_{side}"]),
            "box_long_side_px": _quantiles(np.maximum(width, height)),
            "keypoint_visible": {k: round(float(kp.loc[kp.keypoint == k, f"visible_{side}"].mean()), 3) for k in KEYPOINTS},
            "occluded": _quantiles(labelled[f"occluded_{side}"]),
        }
    out["length_mm"] = _quantiles(fish["length_mm"])
    return out


def _quantiles(values) -> dict:
    values = pd.Series(values).dropna()
    if values.empty:
        return {}
    q = np.quantile(values, [0.0, 0.05, 0.5, 0.95, 1.0])
    return dict(zip(("min", "p5", "median", "p95", "max"), (round(float(v), 3) for v in q)))
