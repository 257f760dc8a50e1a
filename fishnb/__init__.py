"""fishnb: measure small fish in an aquarium from stereo pairs taken through the glass.

The names a notebook needs, one per step: the rig (:func:`load_rig`,
:func:`save_rig`, :class:`StereoRig`, whose ``triangulate`` and
``epipolar_curve`` do the refractive geometry), lengths from stereo
keypoints (:func:`read_keypoints`, :func:`measure_lengths`), detection
(:func:`load_detector`; ``fishnb.detect.detect`` runs it), measuring stereo pairs
(:func:`find_pairs`, :class:`OnnxDetector`, :func:`measure_pairs`,
:class:`PipelineConfig`, :class:`MeasurementFilters`) and growth
(:func:`read_measurements`, :func:`analyse_growth`, :class:`GrowthOptions`,
:func:`write_growth_outputs`).  Each is imported on first use, so
``import fishnb`` stays quick; the stages' own names live in their packages
(``fishnb.stereo``, ``fishnb.detect``, ``fishnb.growth``, ...), figures in
``fishnb.plotting`` and widgets in ``fishnb.widgets``.

Importing fishnb turns on JAX's 64-bit mode for this process: the refraction
geometry is exact to sub-micrometre only in float64, and JAX fixes the
precision of every array created after the switch, so the package has to set
it before any of its arrays exist.  Code that needs float32 elsewhere can pass
explicit ``dtype=jnp.float32``.
"""

import importlib as _importlib

import jax as _jax

_jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"

# Public name -> the module that defines it.
_PUBLIC = {
    "StereoRig": "fishnb.rig",
    "load_rig": "fishnb.formats.rig_file",
    "save_rig": "fishnb.formats.rig_file",
    "read_keypoints": "fishnb.lengths",
    "measure_lengths": "fishnb.lengths",
    "load_detector": "fishnb.detect",  # and fishnb.detect.detect: the subpackage's name is taken
    "find_pairs": "fishnb.stereo",
    "OnnxDetector": "fishnb.stereo",
    "measure_pairs": "fishnb.stereo",
    "PipelineConfig": "fishnb.stereo",
    "MeasurementFilters": "fishnb.stereo",
    "read_measurements": "fishnb.growth",
    "analyse_growth": "fishnb.growth",
    "GrowthOptions": "fishnb.growth",
    "write_growth_outputs": "fishnb.results",
}
__all__ = sorted(_PUBLIC)


def __getattr__(name: str):
    if name in _PUBLIC:
        value = getattr(_importlib.import_module(_PUBLIC[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'fishnb' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__} - {"_jax", "_importlib", "_PUBLIC"})
