"""Progress reporters of the executor: a tqdm bar for the command line, a callback for the API.

A reporter is told the total once (`AbstractProgress.start`), then how many items each finished
chunk added (`update`), and receives one-line notes (`note`: chunks reused on resume, a
corrupted chunk file replaced). In the manner of diffrax's ``progress_meter=``.
"""

import abc
import sys
from collections.abc import Callable
from typing import Any

from .._core._validation import check_callable


class AbstractProgress(abc.ABC):
    """What the executor tells about a run as it goes."""

    @abc.abstractmethod
    def start(self, total: int, done: int, description: str) -> None:
        """A run of ``total`` items begins, ``done`` of them already finished (resumed)."""

    @abc.abstractmethod
    def update(self, count: int) -> None:
        """``count`` more items are finished."""

    @abc.abstractmethod
    def note(self, message: str) -> None:
        """A one-line message for the user (resumption, a replaced file)."""

    def close(self) -> None:  # noqa: B027 (most reporters have nothing to close)
        """The run is over."""


class NoProgress(AbstractProgress):
    """Reports nothing (notes included)."""

    def start(self, total: int, done: int, description: str) -> None:
        """Do nothing."""

    def update(self, count: int) -> None:
        """Do nothing."""

    def note(self, message: str) -> None:
        """Do nothing."""


class TextProgress(AbstractProgress):
    """A tqdm bar on standard error (trajectories per second and ETA); notes are printed
    above it. ``enabled=False`` hides the bar but still prints the notes."""

    def __init__(self, *, enabled: bool = True, unit: str = "traj", file: Any = None):
        self.enabled = enabled
        self.unit = unit
        self.file = sys.stderr if file is None else file
        self._bar: Any = None

    def start(self, total: int, done: int, description: str) -> None:
        """Open the bar at ``done`` of ``total``."""
        from tqdm.auto import tqdm

        self._bar = tqdm(
            total=total,
            initial=done,
            unit=self.unit,
            unit_scale=total >= 10_000,
            desc=description,
            disable=not self.enabled,
            file=self.file,
            smoothing=0.1,
        )

    def update(self, count: int) -> None:
        """Advance the bar."""
        if self._bar is not None:
            self._bar.update(count)

    def note(self, message: str) -> None:
        """Print ``message`` (above the bar, if one is open)."""
        if self._bar is not None and not self._bar.disable:
            self._bar.write(message, file=self.file)
        else:
            print(message, file=self.file)

    def close(self) -> None:
        """Close the bar."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class CallbackProgress(AbstractProgress):
    """Calls ``callback(done, total)`` after every chunk and ``on_note(message)`` for notes
    (default: notes are dropped)."""

    def __init__(
        self,
        callback: Callable[[int, int], None],
        on_note: Callable[[str], None] | None = None,
    ):
        check_callable("callback", callback)
        if on_note is not None:
            check_callable("on_note", on_note)
        self.callback = callback
        self.on_note = on_note
        self.done = 0
        self.total = 0

    def start(self, total: int, done: int, description: str) -> None:
        """Remember the total; report the resumed count."""
        self.total, self.done = total, done
        self.callback(self.done, self.total)

    def update(self, count: int) -> None:
        """Report the new count."""
        self.done += count
        self.callback(self.done, self.total)

    def note(self, message: str) -> None:
        """Pass ``message`` on."""
        if self.on_note is not None:
            self.on_note(message)


def as_progress(progress: "bool | AbstractProgress | None") -> AbstractProgress:
    """``True``/``False``: a `TextProgress` with the bar shown or hidden; a reporter as is."""
    if progress is None or isinstance(progress, bool):
        return TextProgress(enabled=bool(progress))
    if not isinstance(progress, AbstractProgress):
        raise ValueError(
            f"progress = {progress!r} is not allowed: give True, False or an AbstractProgress "
            "(e.g. CallbackProgress(lambda done, total: ...))"
        )
    return progress
