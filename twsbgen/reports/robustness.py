"""What `twsbgen robustness` prints: each controller's fall rate with its 95% Wilson interval,
from a finished campaign (:class:`~twsbgen.app.robustness.CampaignResult`).

The campaign's files (samples.csv, summary.md, plots) are :mod:`twsbgen.robustness.report`'s,
written as the campaign ends; the campaign is :mod:`twsbgen.robustness`, the use case
:mod:`twsbgen.app.robustness`, the click shell :mod:`twsbgen.commands.robustness`.
"""

from __future__ import annotations

__all__ = ["summary_lines"]


def summary_lines(result):
    """For each controller of the campaign, how many closed loops fell, in % with the 95% Wilson
    interval (twsbgen.robustness.report.wilson_interval)."""
    from ..robustness.report import wilson_interval
    for name, (fell, n) in result.falls().items():
        low, high = wilson_interval(fell, n)
        yield (f"  {name}: {fell} of {n} closed loops fell ({100 * fell / n:.2f}%, "
               f"95% interval {100 * low:.2f}% to {100 * high:.2f}%)")
