"""The figure helpers every stage that draws shares: matplotlib without a screen, atomic PNG files.

matplotlib is heavy to import, so :func:`pyplot` imports it on first use
(the Agg backend: no screen needed); :func:`save` renders a figure to PNG
bytes in memory and writes them with :func:`verne_mb.files.write_bytes`, so a
figure is never half written. It sits below :mod:`verne_mb.report`,
:mod:`verne_mb.tolerance`, :mod:`verne_mb.geometric` and
:mod:`verne_mb.workspace`, which draw with it.
"""

from __future__ import annotations

import io
from pathlib import Path

from verne_mb import files


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend, imported on first use."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: Path, dpi: int) -> Path:
    """Render ``fig`` to PNG at ``dpi``, close it and write ``path`` atomically.

    Args:
        fig: a matplotlib figure.
        path: the PNG file.
        dpi: dots per inch of the image.

    Returns:
        ``path``.
    """
    plt = pyplot()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    plt.close(fig)
    return files.write_bytes(Path(path), buffer.getvalue())
