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


def active() -> str | None:
    """The folder JAX's persistent compilation cache is using in this process, None when it is not on."""
    return jax.config.jax_compilation_cache_dir or None


def enable(path: str | Path | None = None) -> Path | None:
    """Point JAX's persistent compilation cache at ``path`` (default :func:`cache_dir`; no-op when it is off or unwritable).

    Worker processes are given their parent's :func:`active` folder, so that they load what it compiled.
    """
    path = Path(path) if path is not None else cache_dir()
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return path
