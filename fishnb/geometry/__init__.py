"""Exact refraction geometry in JAX: cameras, flat ports, triangulation, epipolar curves.

Pure JAX, no I/O.  Every function takes any leading batch shape, and marks
what it cannot compute (rays that miss the glass, total internal reflection,
points on the camera side of the glass) with NaN and a ``valid`` mask.
"""

from fishnb.geometry.axial import AxialCrossings, SideView, axial_crossings, side_view
from fishnb.geometry.camera import Camera, distort, pixel_to_direction, project_in_air, undistort
from fishnb.geometry.compare import compare_forward_projection
from fishnb.geometry.epipolar import EpipolarBends, EpipolarCurve, distance_to_curve, epipolar_bends, epipolar_curve
from fishnb.geometry.pinhole import fit_underwater_pinhole
from fishnb.geometry.polynomial import project_polynomial
from fishnb.geometry.port import FlatPort, Ray, backproject, project, refract
from fishnb.geometry.triangulate import Triangulation, closest_point, triangulate

__all__ = [
    "AxialCrossings",
    "Camera",
    "EpipolarBends",
    "EpipolarCurve",
    "FlatPort",
    "Ray",
    "SideView",
    "Triangulation",
    "axial_crossings",
    "backproject",
    "closest_point",
    "compare_forward_projection",
    "distance_to_curve",
    "distort",
    "epipolar_bends",
    "epipolar_curve",
    "fit_underwater_pinhole",
    "pixel_to_direction",
    "project",
    "project_in_air",
    "project_polynomial",
    "refract",
    "side_view",
    "triangulate",
    "undistort",
]
