"""What resumable runs (`sweep`, `tune`) share: atomic files and a fingerprint of a system."""

import hashlib
import os
import re
import tempfile
from pathlib import Path

import jax
import numpy as np


def atomic_write(path: Path, write) -> None:
    """Write through ``write(file)`` to a temporary file beside ``path``, then rename it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def system_fingerprint(system) -> str:
    """A SHA-256 of a pytree's structure and leaves (dtype, shape, bytes): what a resumed run
    checks that it continues the same system with."""
    leaves, treedef = jax.tree.flatten(system)
    digest = hashlib.sha256(re.sub(r" at 0x[0-9a-fA-F]+", "", str(treedef)).encode())
    for leaf in leaves:
        array = np.asarray(leaf)
        digest.update(str((array.dtype, array.shape)).encode())
        digest.update(array.tobytes())
    return digest.hexdigest()
