"""The one plotting helper: figures drawn on matplotlib's Agg canvas, never through pyplot.

pyplot keeps global state and switching its backend changes a notebook user's session; a
:class:`matplotlib.figure.Figure` with its own FigureCanvasAgg touches neither. PNGs carry no
version string, so the same run writes the same bytes.
"""

from __future__ import annotations

from ..laws import LAWS

__all__ = ["figure", "save", "PNG_METADATA", "LOOP_COLOURS", "OWN_PANELS_RATIO", "law_colour",
           "rms", "own_panels"]

PNG_METADATA = {"Software": None}   # no version string: the same run gives the same bytes

# The colours of analyze's loops that are not laws of the registry (a law's is its record's).
LOOP_COLOURS = {"lqr": "tab:green", "open_loop": "0.45"}


def law_colour(law):
    """The colour of ``law`` in every plot (simulate, analyze, the notebook's Result.plot): its
    registry record's; a linear form is drawn in its law's colour (anpd_band: anpd's,
    lqr_cascade: the lqr law's); analyze's other loops (open_loop; its LQR state feedback, whose
    key "lqr" is also the lqr law's name, takes LOOP_COLOURS there) theirs; grey for any other."""
    base = law.removesuffix("_band").removesuffix("_cascade")
    if base in LAWS:
        return LAWS[base].colour
    return LOOP_COLOURS.get(law, "0.3")


# A run whose RMS excursion (error, for the position) is this many times another's gets a panel
# of its own, each on its own y-scale (else one overlay): simulate's plots and analyze's.
OWN_PANELS_RATIO = 4.0


def rms(values) -> float:
    """The root mean square of ``values`` (0 for none)."""
    import numpy as np
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else 0.0


def own_panels(sizes) -> bool:
    """Whether runs of RMS excursions ``sizes`` get a panel each: more than one, and the largest
    OWN_PANELS_RATIO times the smallest (RMS, not the peak: a clamped command peaks at the
    limit whatever its law does)."""
    return len(sizes) > 1 and max(sizes) > OWN_PANELS_RATIO * max(min(sizes), 1e-12)


def figure(width, height, dpi=100):
    """A new Figure of ``width`` x ``height`` inches on its own Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width, height), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def save(fig, path, dpi=None, tight=False):
    """Write ``fig`` as PNG to ``path`` at ``dpi`` (default the figure's; tight: lay out the
    axes first)."""
    if dpi is not None and dpi != fig.dpi:
        # laid out at the dpi it is drawn at, the text extents measured for the layout are
        # the drawing's too (matplotlib caches them per renderer): a quarter of the time
        fig.set_dpi(dpi)
    if tight:
        fig.tight_layout()
        # laid out once: with no layout engine left, savefig draws once instead of first
        # drawing without rendering to run the (placeholder) engine, a sixth of the time
        fig.set_layout_engine(None)
    fig.savefig(path, format="png", dpi=fig.dpi, metadata=PNG_METADATA)
