"""JAX's persistent compilation cache, in a per-user folder keyed by the versions that make a
program: a command run a second time loads its programs instead of compiling them.

JAX keys each entry by the program and the compiler's options already; the folder adds the
versions of jax, jaxlib and ptsmc_jax, so that upgrading any of them starts a fresh folder
rather than growing an old one. The cache has a size limit, which makes JAX guard every read
and write with a file lock (``filelock``): worker processes that compile the same program at
once neither tear an entry nor read a torn one.
"""

import os
from importlib import metadata
from pathlib import Path

import jax

from .._core._names import CACHE_VARIABLE

#: The environment variable that moves the cache (a folder) or turns it off (``off``, ``0``,
#: ``none``, ``false``, ``no`` or empty).
ENVIRONMENT_VARIABLE = CACHE_VARIABLE
_OFF = {"", "0", "off", "none", "false", "no"}
#: The cache's size limit [bytes]; the least recently used entries are evicted beyond it.
MAX_SIZE = 2 * 2**30


def _version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "unknown"


def cache_directory(path: str | Path | None = None) -> Path | None:
    """The folder of the compilation cache: ``path`` if given, else ``$PTSMC_JAX_CACHE_DIR``
    (``None`` where it says ``off``), else the per-user cache folder
    (``$XDG_CACHE_HOME``, default ``~/.cache``) ``/ptsmc_jax``; in each, one sub-folder per
    version triple ``jax-<v>_jaxlib-<v>_ptsmc_jax-<v>``."""
    if path is None:
        configured = os.environ.get(ENVIRONMENT_VARIABLE)
        if configured is not None and configured.strip().lower() in _OFF:
            return None
        if configured:
            path = configured
        else:
            base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
            path = Path(base) / "ptsmc_jax"
    versions = "_".join(f"{name}-{_version(name)}" for name in ("jax", "jaxlib", "ptsmc_jax"))
    return Path(path).expanduser() / versions


def enable_compilation_cache(path: str | Path | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache (``jax_compilation_cache_dir``) in
    `cache_directory` ``(path)``, for this process and the worker processes it starts, and
    return the folder (``None``, and nothing changed, where ``$PTSMC_JAX_CACHE_DIR`` turns it
    off). Every program is kept, however short its compilation, so that a warm run compiles
    nothing; the folder is limited to `MAX_SIZE` bytes.

    The ``ptsmc`` command line calls this unless given ``--no-cache``; the library leaves it
    to the caller (call it before the first compilation).
    """
    folder = cache_directory(path)
    if folder is None:
        return None
    folder.mkdir(parents=True, exist_ok=True)
    settings = {
        "jax_compilation_cache_dir": str(folder),
        "jax_persistent_cache_min_compile_time_secs": 0.0,
        "jax_persistent_cache_min_entry_size_bytes": 0,
        "jax_compilation_cache_max_size": MAX_SIZE,
    }
    for name, value in settings.items():
        jax.config.update(name, value)
        os.environ[name.upper()] = str(value)  # what worker processes read when JAX starts
    return folder
