"""StereoRig: two cameras and their flat port(s), and the ``rig.json`` object it is stored as.

The file format is the one in the project's design notes::

    {"fishnb_rig": 1, "units": "mm",
     "cameras": {"left":  {"K": ..., "dist": ..., "size": [w, h], "R": ..., "t": ...},
                 "right": {..., "port": {...}}},       # optional per-camera port
     "port": {"normal": [nx, ny, nz], "distance": 40.0, "thickness": 10.0,
              "n_air": 1.0, "n_glass": 1.5, "n_water": 1.333}}

The world frame is the left camera's frame.  Keys fishnb does not know are
kept and written back on save.  Files are read and written at the edge,
:mod:`fishnb.formats.rig_file` (``rig.json``; OpenCV stereo calibrations by
:mod:`fishnb.formats.opencv`): this module holds the rig and its JSON object
(:func:`rig_from_dict`, :func:`rig_to_dict`).
"""

import json
import math
import warnings
from collections.abc import Mapping

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from fishnb.errors import FishnbInputError
from fishnb.geometry import camera as camera_model
from fishnb.geometry.camera import Camera
from fishnb.geometry.dlt import DLTRig
from fishnb.geometry.epipolar import DEPTH_RANGE_MM, N_SAMPLES, EpipolarCurve, epipolar_curve
from fishnb.geometry.port import FlatPort, camera_glass_distance, project
from fishnb.geometry.triangulate import Triangulation, triangulate

FORMAT_VERSION = 1
PORT_FIELDS = ("normal", "distance", "thickness", "n_air", "n_glass", "n_water")
PORT_DEFAULTS = {"n_air": 1.0, "n_glass": 1.5, "n_water": 1.333}
# Refractive indices a rig can have in visible light, 0-40 C: air; glass, acrylic, polycarbonate or sapphire; fresh to sea water.
INDEX_RANGES = {"n_air": (1.0, 1.01), "n_glass": (1.3, 2.0), "n_water": (1.3, 1.4)}
# The left camera's pose: it defines the world frame.  Formats that give no pose for it (OpenCV, MATLAB) take this one.
WORLD_POSE = {"R": np.eye(3).tolist(), "t": [0.0, 0.0, 0.0]}
MIN_BASELINE_MM = 1e-3


class Extra(Mapping):
    """Read-only, hashable view of the keys of a rig file that fishnb does not interpret."""

    def __init__(self, values: Mapping | None = None):
        self._values = json.loads(json.dumps(dict(values or {})))
        self._key = json.dumps(self._values, sort_keys=True)

    def __getitem__(self, key):
        return self._values[key]

    def __iter__(self):
        return iter(self._values)

    def __len__(self):
        return len(self._values)

    def __hash__(self):
        return hash(self._key)

    def __eq__(self, other):
        return isinstance(other, Extra) and self._key == other._key

    def as_dict(self) -> dict:
        return json.loads(self._key)


class StereoRig(eqx.Module):
    """Two cameras (world frame = left camera) and the port each looks through.

    ``port_left`` / ``port_right`` are None for a camera in air (an in-air
    calibration, or the refraction-ignorant baseline).
    """

    left: Camera
    right: Camera
    port_left: FlatPort | None
    port_right: FlatPort | None
    extra: Extra = eqx.field(static=True, default_factory=Extra)

    @property
    def port(self) -> FlatPort | None:
        """The left camera's port (the shared one unless the right camera overrides it)."""
        return self.port_left

    @property
    def baseline_mm(self) -> float:
        return float(jnp.linalg.norm(self.right.centre_world - self.left.centre_world))

    def view(self, side: str) -> tuple[Camera, FlatPort | None]:
        """``(camera, port)`` of ``"left"`` or ``"right"``."""
        if side == "left":
            return self.left, self.port_left
        if side == "right":
            return self.right, self.port_right
        raise ValueError(f"side must be 'left' or 'right', not {side!r}")

    @classmethod
    def from_dlt(cls, rig: DLTRig) -> "StereoRig":
        """The pinhole cameras, in air, that a DLT rig's two views are (:meth:`fishnb.geometry.dlt.DLTCamera.as_pinhole`).

        They project every point where the DLTs do; the world frame moves
        from the DLT's (the calibration board's) to the left camera's, which
        changes no length.  Both views need their image size.
        """
        K_left, R_left, t_left = rig.left.as_pinhole()
        K_right, R_right, t_right = rig.right.as_pinhole()
        R_right_left = R_right @ R_left.T
        left = Camera.create(K_left, size=rig.left.size)
        right = Camera.create(K_right, R=R_right_left, t=t_right - R_right_left @ t_left, size=rig.right.size)
        return cls(left, right, None, None, Extra(rig.extra or {}))

    def in_air(self) -> "StereoRig":
        """The same cameras with the glass ignored (the pinhole baseline)."""
        return StereoRig(self.left, self.right, None, None, self.extra)

    def with_port(self, **changes) -> "StereoRig":
        """A copy with port fields replaced on both ports, e.g. ``rig.with_port(distance=42.0)``."""
        def changed(port):
            if port is None:
                return None
            fields = {name: changes.get(name, getattr(port, name)) for name in PORT_FIELDS}
            return FlatPort.create(**fields)

        return StereoRig(self.left, self.right, changed(self.port_left), changed(self.port_right), self.extra)

    def with_extra(self, **values) -> "StereoRig":
        return StereoRig(self.left, self.right, self.port_left, self.port_right, Extra({**self.extra, **values}))

    def geometry(self) -> "StereoRig":
        """The rig without its file's other keys: what compiled functions take (``extra`` is static, so two rigs that
        differ only there, e.g. the recordings of an archive, would each trace and compile them again)."""
        return StereoRig(self.left, self.right, self.port_left, self.port_right) if self.extra else self

    def project(self, p_world):
        """Exact pixels of world points in both images: ``(uv_left, uv_right, valid_left, valid_right)``."""
        return _project_both(self.geometry(), jnp.asarray(p_world, float))

    def triangulate(self, uv_left, uv_right, refine: bool = False) -> Triangulation:
        """Triangulate pixel pairs through the ports (see :func:`fishnb.geometry.triangulate`)."""
        return _triangulate(self.geometry(), jnp.asarray(uv_left, float), jnp.asarray(uv_right, float), refine)

    def epipolar_curve(self, uv_px, source: str = "left", depth_range_mm=DEPTH_RANGE_MM, n_samples: int = N_SAMPLES) -> EpipolarCurve:
        """Epipolar curves in the other image of pixels of ``source``."""
        target = "right" if source == "left" else "left"
        return _epipolar(self.geometry(), source, target, jnp.asarray(uv_px, float), tuple(depth_range_mm), n_samples)


@eqx.filter_jit
def _project_both(rig: StereoRig, p_world):
    uv_left, valid_left = project(rig.left, rig.port_left, p_world)
    uv_right, valid_right = project(rig.right, rig.port_right, p_world)
    return uv_left, uv_right, valid_left, valid_right


@eqx.filter_jit
def _triangulate(rig: StereoRig, uv_left, uv_right, refine):
    return triangulate(rig.left, rig.port_left, rig.right, rig.port_right, uv_left, uv_right, refine=refine)


@eqx.filter_jit
def _epipolar(rig: StereoRig, source, target, uv_px, depth_range_mm, n_samples):
    return epipolar_curve(*rig.view(source), *rig.view(target), uv_px, depth_range_mm, n_samples)


# ---------------------------------------------------------------- validation


def _matrix(value, shape, where: str) -> np.ndarray:
    """``value`` as finite numbers of ``shape`` (``None``: any nesting, flattened); errors name ``where``."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise FishnbInputError(f"{where} must be numbers{f' of shape {shape}' if shape else ''}, got {value!r:.80}") from None
    if shape is not None and array.shape != shape:
        raise FishnbInputError(f"{where} must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise FishnbInputError(f"{where} contains NaN or infinite values")
    return array if shape is not None else array.ravel()


def _rotation(value, where: str) -> np.ndarray:
    R = _matrix(value, (3, 3), where)
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise FishnbInputError(
            f"{where} is not a rotation matrix (R R^T = I and det R = +1 fail by more than 1e-6); "
            "if it came from MATLAB, transpose it"
        )
    return R


def _camera(entry, where: str) -> Camera:
    if not isinstance(entry, Mapping):
        raise FishnbInputError(f"{where} must be an object with K, dist, size, R, t")
    for field in ("K", "dist", "size", "R", "t"):
        if field not in entry:
            hint = " (the left camera defines the world frame: R [[1,0,0],[0,1,0],[0,0,1]], t [0,0,0])" if field in "Rt" else ""
            raise FishnbInputError(f"{where} has no {field!r}{hint}")
    K = _matrix(entry["K"], (3, 3), f"{where}.K")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0:
        raise FishnbInputError(f"{where}.K must be [[fx,s,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0")
    dist = _matrix(entry["dist"], None, f"{where}.dist")
    if dist.size not in camera_model.DIST_LENGTHS:
        raise FishnbInputError(f"{where}.dist has {dist.size} coefficients; OpenCV uses 4, 5, 8, 12 or 14")
    size = _matrix(entry["size"], (2,), f"{where}.size")
    if np.any(size <= 0) or np.any(size != np.round(size)):
        raise FishnbInputError(f"{where}.size must be [width, height] in whole pixels")
    R = _rotation(entry["R"], f"{where}.R")
    t = _matrix(entry["t"], (3,), f"{where}.t")
    return Camera.create(K, dist, R, t, tuple(int(s) for s in size))


def _port(entry, where: str) -> FlatPort:
    if not isinstance(entry, Mapping):
        raise FishnbInputError(f"{where} must be an object with {', '.join(PORT_FIELDS)}")
    values = {**PORT_DEFAULTS, **entry}
    for field in ("normal", "distance", "thickness"):
        if field not in values:
            raise FishnbInputError(f"{where} has no {field!r}")
    normal = _matrix(values["normal"], (3,), f"{where}.normal")
    norm = float(np.linalg.norm(normal))
    if norm == 0:
        raise FishnbInputError(f"{where}.normal is the zero vector")
    if abs(norm - 1.0) > 1e-9:
        warnings.warn(f"{where}.normal has length {norm:.6g}; normalising it", stacklevel=3)
        normal = normal / norm
    scalars = {}
    for field in PORT_FIELDS[1:]:
        try:
            scalars[field] = float(values[field])
        except (TypeError, ValueError):
            raise FishnbInputError(f"{where}.{field} must be a number, got {values[field]!r}") from None
        if not math.isfinite(scalars[field]):
            raise FishnbInputError(f"{where}.{field} must be finite")
    if scalars["thickness"] < 0:
        raise FishnbInputError(f"{where}.thickness must be >= 0 mm, got {scalars['thickness']}")
    for field, (low, high) in INDEX_RANGES.items():
        if not low <= scalars[field] <= high:
            raise FishnbInputError(
                f"{where}.{field} is {scalars[field]:g}; a refractive index of {field[2:]} lies in [{low:g}, {high:g}] "
                "(air 1.0, glass 1.5, water 1.333: are two of them swapped?)"
            )
    return FlatPort.create(normal, **scalars)


def _check_geometry(rig: StereoRig, where: str) -> None:
    """The cameras apart, each on the air side of its glass and looking into the water."""
    if rig.baseline_mm < MIN_BASELINE_MM:
        raise FishnbInputError(
            f"{where}: the two cameras sit at the same place (baseline {rig.baseline_mm:.3g} mm); cameras.right.R and t "
            "are the right camera's pose relative to the left one (OpenCV's R, T)"
        )
    for side in ("left", "right"):
        camera, port = rig.view(side)
        if port is None:
            continue
        gap = float(camera_glass_distance(camera, port))
        if gap <= 0:
            raise FishnbInputError(
                f"{where}: the {side} camera is {-gap:.3g} mm on the water side of the glass "
                "(port.distance must exceed normal . camera centre; the normal points from the cameras into the water)"
            )
        facing = float(jnp.dot(port.normal, camera.optical_axis_world))
        if facing <= 0:
            raise FishnbInputError(
                f"{where}: the glass normal points back at the {side} camera (normal . viewing direction = {facing:.2f}); "
                "it must point from the cameras into the water: flip the normal's sign"
            )


def rig_from_dict(data: Mapping, where: str = "rig") -> StereoRig:
    """Build and check a rig from the parsed JSON of a ``rig.json``; ``where`` names it in errors."""
    if not isinstance(data, Mapping):
        raise FishnbInputError(f"{where}: expected a JSON object")
    version = data.get("fishnb_rig")
    if version != FORMAT_VERSION:
        raise FishnbInputError(f"{where}: 'fishnb_rig' must be {FORMAT_VERSION} (got {version!r}); is this a fishnb rig file?")
    if data.get("units", "mm") != "mm":
        raise FishnbInputError(f"{where}: units must be 'mm', got {data['units']!r}")
    cameras = data.get("cameras")
    if not isinstance(cameras, Mapping) or not {"left", "right"} <= set(cameras):
        raise FishnbInputError(f"{where}: 'cameras' must hold 'left' and 'right'")
    left = _camera(cameras["left"], f"{where}: cameras.left")
    right = _camera(cameras["right"], f"{where}: cameras.right")
    shared = _port(data["port"], f"{where}: port") if data.get("port") is not None else None
    ports = []
    for side in ("left", "right"):
        override = cameras[side].get("port")
        ports.append(_port(override, f"{where}: cameras.{side}.port") if override is not None else shared)
    known = {"fishnb_rig", "units", "cameras", "port"}
    extra = {key: value for key, value in data.items() if key not in known}
    camera_extra = {
        side: {k: v for k, v in cameras[side].items() if k not in {"K", "dist", "size", "R", "t", "port"}}
        for side in ("left", "right")
    }
    if any(camera_extra.values()):
        extra["_camera_extra"] = camera_extra
    rig = StereoRig(left, right, ports[0], ports[1], Extra(extra))
    _check_geometry(rig, where)
    return rig


def _list(array) -> list:
    return np.asarray(array, dtype=float).tolist()


def _port_dict(port: FlatPort) -> dict:
    return {"normal": _list(port.normal), **{name: float(getattr(port, name)) for name in PORT_FIELDS[1:]}}


def _camera_dict(camera: Camera) -> dict:
    return {
        "K": _list(camera.K),
        "dist": _list(camera.dist_coefficients()),
        "size": list(camera.size),
        "R": _list(camera.R_cam_world),
        "t": _list(camera.t_cam_world),
    }


def rig_to_dict(rig: StereoRig) -> dict:
    """The JSON object of a rig (inverse of :func:`rig_from_dict`)."""
    extra = rig.extra.as_dict()
    camera_extra = extra.pop("_camera_extra", {})
    cameras = {side: {**_camera_dict(getattr(rig, side)), **camera_extra.get(side, {})} for side in ("left", "right")}
    data = {"fishnb_rig": FORMAT_VERSION, "units": "mm", "cameras": cameras}
    if rig.port_left is not None:
        data["port"] = _port_dict(rig.port_left)
    if rig.port_right is not None and (rig.port_left is None or _port_dict(rig.port_right) != data["port"]):
        cameras["right"]["port"] = _port_dict(rig.port_right)
    if rig.port_left is None and rig.port_right is not None:
        data.pop("port", None)
    return {**data, **extra}
