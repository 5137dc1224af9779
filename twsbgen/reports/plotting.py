"""The one plotting helper: figures drawn on matplotlib's Agg canvas, never through pyplot.

pyplot keeps global state and switching its backend changes a notebook user's session; a
:class:`matplotlib.figure.Figure` with its own FigureCanvasAgg touches neither. PNGs carry no
version string, so the same run writes the same bytes.
"""

from __future__ import annotations

__all__ = ["figure", "save", "PNG_METADATA"]

PNG_METADATA = {"Software": None}   # no version string: the same run gives the same bytes


def figure(width, height, dpi=100):
    """A new Figure of ``width`` x ``height`` inches on its own Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width, height), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def save(fig, path, dpi=None, tight=False):
    """Write ``fig`` as PNG to ``path`` (tight: lay out the axes first)."""
    if tight:
        fig.tight_layout()
    fig.savefig(path, format="png", dpi=dpi if dpi is not None else fig.dpi, metadata=PNG_METADATA)
