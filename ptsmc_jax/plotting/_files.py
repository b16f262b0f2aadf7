"""Writing a figure to a file: the one place the toolkit calls ``savefig``."""

from pathlib import Path

import matplotlib.pyplot as plt
from matplotlib.figure import Figure


def save_figure(figure: Figure, path: str | Path, *, dpi: int = 130) -> Path:
    """Write ``figure`` to ``path`` (format from the suffix) at ``dpi`` and close it, so that
    a long run that draws many figures does not keep them all in memory. Returns the path."""
    path = Path(path)
    figure.savefig(path, dpi=dpi)
    plt.close(figure)
    return path
