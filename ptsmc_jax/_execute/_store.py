"""The one store of resumable runs: a fingerprinted folder of atomically written chunk files.

A run (a sweep, a worst-case search, a tuning run) claims its folder by writing a record
``DIR/<record>`` with the fingerprint of everything that shapes its results; a run started
again with the same folder must have the same fingerprint, or it is refused with the settings
that differ. Finished chunks are written atomically to ``DIR/chunks/chunk_NNNNN.npz``; on
resume every readable chunk that holds the expected range and arrays is reused, and a file
that is truncated or corrupted is recomputed, with a note naming it.
"""

import hashlib
import json
import os
import re
import tempfile
import zipfile
import zlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ._encode import dumps, from_json, to_json
from ._progress import AbstractProgress, NoProgress

#: What reading a damaged ``.npz`` may raise (a truncated zip, a bad CRC, a wrong header).
_UNREADABLE = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)


def _file_mode() -> int:
    """``0o666`` less the process umask: the mode ``open()`` would give a new file."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write(path: Path, write: Callable[[Any], None]) -> None:
    """Write through ``write(file)`` to a temporary file beside ``path``, then rename it.

    The file gets the mode of an ordinarily created file (``0o666`` less the umask), not the
    ``0o600`` of the temporary file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
        os.chmod(temporary, _file_mode())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def write_text(path: Path, text: str) -> None:
    """`atomic_write` of a text file (UTF-8)."""
    atomic_write(path, lambda file: file.write(text.encode()))


def write_json(path: Path, value: Any) -> None:
    """`atomic_write` of ``value`` as JSON through the one encoder (`to_json`)."""
    write_text(path, dumps(value))


def read_json(path: Path) -> Any:
    """A JSON file `write_json` wrote, its ``"inf"``, ``"-inf"`` and ``"nan"`` strings read back
    as floats (`decode_float`): the inverse of `write_json` for the data the toolkit writes."""
    return from_json(json.loads(Path(path).read_text()))


def write_arrays(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """`atomic_write` of a ``.npz`` of ``arrays``."""
    atomic_write(path, lambda file: np.savez(file, **arrays))  # pyright: ignore[reportArgumentType]


def read_arrays(path: Path) -> dict[str, np.ndarray]:
    """The arrays of a ``.npz``; ``ValueError`` naming the file if it cannot be read."""
    try:
        with np.load(path) as data:
            return {name: data[name] for name in data.files}
    except _UNREADABLE as error:
        raise ValueError(
            f"{str(path)!r} cannot be read ({type(error).__name__}: {error})"
        ) from None


def system_fingerprint(system: Any) -> str:
    """A SHA-256 of a pytree's structure and leaves (dtype, shape, bytes): what a resumed run
    checks that it continues the same system with."""
    leaves, treedef = jax.tree.flatten(system)
    digest = hashlib.sha256(re.sub(r" at 0x[0-9a-fA-F]+", "", str(treedef)).encode())
    for leaf in leaves:
        array = np.asarray(leaf)
        digest.update(str((array.dtype, array.shape)).encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def fingerprint(config: Mapping[str, Any], *systems: Any) -> str:
    """The fingerprint of a run: its JSON configuration and the leaves of its systems."""
    digest = hashlib.sha256(json.dumps(to_json(config), sort_keys=True).encode())
    for system in systems:
        digest.update(system_fingerprint(system).encode())
    return digest.hexdigest()


def _differences(previous: Any, current: Any, prefix: str = "") -> list[str]:
    """The dotted names of the entries where two JSON configurations differ."""
    if isinstance(previous, dict) and isinstance(current, dict):
        names = []
        for key in sorted(set(previous) | set(current)):
            name = f"{prefix}.{key}" if prefix else str(key)
            if key not in previous or key not in current:
                names.append(name)
            else:
                names.extend(_differences(previous[key], current[key], name))
        return names
    return [] if previous == current else [prefix or "(configuration)"]


class ChunkStore:
    """The folder of one resumable run.

    ``record`` is the file name of the run's record (e.g. ``sweep.json``), ``config`` its
    JSON-able configuration and ``fingerprint`` the hash of ``config`` and the system's leaves
    (`fingerprint`). Constructing the store claims the folder: it writes the record, or checks
    it against an earlier run's and raises ``ValueError`` naming the settings that differ.
    ``is_writer=False`` (the other processes of a multi-process run) reads but never writes.
    """

    def __init__(
        self,
        folder: str | Path,
        *,
        record: str,
        config: Mapping[str, Any],
        fingerprint: str,
        is_writer: bool = True,
        progress: AbstractProgress | None = None,
    ):
        self.folder = Path(folder)
        self.record = self.folder / record
        self.config = to_json(dict(config))
        self.fingerprint = fingerprint
        self.is_writer = is_writer
        self.progress = NoProgress() if progress is None else progress
        self._claim()

    def _claim(self) -> None:
        if self.folder.exists() and not self.folder.is_dir():
            raise ValueError(f"--out {str(self.folder)!r} is a file, not a folder")
        if self.record.exists():
            try:
                previous = json.loads(self.record.read_text())
            except (OSError, json.JSONDecodeError) as error:
                raise ValueError(f"{str(self.record)!r} cannot be read: {error}") from None
            if previous.get("fingerprint") == self.fingerprint:
                return
            differing = _differences(previous.get("config"), self.config)
            what = ", ".join(differing) if differing else "the system's leaves"
            raise ValueError(
                f"the output folder {str(self.folder)!r} holds a run with a different "
                f"configuration ({what} differ); use another --out or delete the folder to "
                "start afresh"
            )
        if self.is_writer:
            write_json(self.record, {"fingerprint": self.fingerprint, "config": self.config})

    def chunk_path(self, index: int) -> Path:
        """The file of chunk ``index``."""
        return self.folder / "chunks" / f"chunk_{index:05d}.npz"

    def load(
        self, bounds: Sequence[tuple[int, int]], names: Sequence[str]
    ) -> dict[int, dict[str, np.ndarray]]:
        """The finished chunks among ``bounds`` (chunk ``i`` covers items
        ``bounds[i][0]:bounds[i][1]``) that hold every array of ``names`` with that many
        rows. A file that cannot be read is noted and will be recomputed (and replaced)."""
        finished: dict[int, dict[str, np.ndarray]] = {}
        for index, (start, stop) in enumerate(bounds):
            path = self.chunk_path(index)
            if not path.exists():
                continue
            try:
                arrays = read_arrays(path)
            except ValueError as error:
                self.progress.note(f"{error}; recomputing chunk {index} and replacing the file")
                continue
            stored = arrays.pop("bounds", None)
            complete = stored is not None and tuple(int(b) for b in stored) == (start, stop)
            complete = complete and all(
                name in arrays and arrays[name].shape[:1] == (stop - start,) for name in names
            )
            if not complete:
                self.progress.note(
                    f"{str(path)!r} does not hold chunk {index} (items {start}:{stop}); "
                    "recomputing it and replacing the file"
                )
                continue
            finished[index] = arrays
        return finished

    def save(self, index: int, start: int, stop: int, arrays: Mapping[str, np.ndarray]) -> None:
        """Write chunk ``index`` (items ``start:stop``) atomically."""
        if self.is_writer:
            write_arrays(self.chunk_path(index), {**arrays, "bounds": np.array([start, stop])})
