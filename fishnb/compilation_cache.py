"""Keep JAX's compiled functions on disk between runs.

Compiling the geometry for a new shape takes seconds on a small CPU; the
command line and the notebooks call :func:`enable` so that a second run, or a
second notebook kernel, loads the compiled code instead.  The folder is
``$FISHNB_CACHE_DIR`` if set, else ``~/.cache/fishnb/jax``; set
``FISHNB_CACHE_DIR=off`` to compile afresh every time.
"""

import os
from pathlib import Path

import jax


def cache_dir() -> Path | None:
    value = os.environ.get("FISHNB_CACHE_DIR", "")
    if value.lower() == "off":
        return None
    return Path(value) if value else Path.home() / ".cache" / "fishnb" / "jax"


def enable() -> Path | None:
    """Point JAX's persistent compilation cache at :func:`cache_dir` (no-op when it is off or unwritable)."""
    path = cache_dir()
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return path
