"""Robustness campaigns: many closed loops on drawn robots, sensors and delays (docs/robustness.md).

A *campaign* (TOML) says what varies: robot parameters (relative or absolute, uniform or normal
spreads), sensor noise levels, measurement and actuation delays in whole control periods, a
torque-limit scale, a disturbance-amplitude scale, and which scenarios run (the paper's cases
and scenario files, whose text the campaign's manifest keeps). A campaign of
``samples`` draws is cut into *chunks* of ``chunk_size`` draws; a chunk is the unit of work sent
to an executor and the unit saved to disk (OUT/chunks/), so an interrupted campaign resumes.

Randomness: draw ``i`` (a robot, its delays, scales and noise levels) comes from
``SeedSequence(seed, spawn_key=(i, 0))`` and its sensor noise in case ``c`` from
``SeedSequence(seed, spawn_key=(i, 1, Campaign.noise_key(c)))`` (a case's position in CASES,
a scenario file's 3 + its position among the files): these are children of
``SeedSequence(seed).spawn(...)``, keyed by the global sample index, so a chunk's draws do not
depend on the chunk size, the number of workers or the order in which chunks run, and every
controller of a comparison sees the same robots and the same noise.

The stages, one module each (this package re-exports their public names):

- :mod:`.campaign`: Variable, Campaign, load_campaign (reading and validating the file);
- :mod:`.draws`: DrawSet (the seeded draws), Batcher, LoopCache, simulate_draws (draw_batches,
  pipeline);
- :mod:`.runner`: Plan, make_plan, run_chunk, the executors and backends (InlineExecutor,
  process_executor, backend_executor, run_on_backend), read_plan, the versions a campaign runs
  with (software), run_campaign;
- :mod:`.cluster`: what a campaign on Dask can lose (DaskWatch, LOST_AFTER) and its one line
  (BackendLost);
- :mod:`.files`: the chunk files (stamped, their SHA-256 kept in the manifest) and the
  manifest's text;
- :mod:`.report`: samples.csv, summary.md, the sensitivity ranking, fall-rate plots, write_report;
- :mod:`.tuning`: robust_evaluator, the objective of ``twsbgen tune --robust``.
"""

from __future__ import annotations

from . import campaign, cluster, draws, files, report, runner, tuning
from .campaign import *  # noqa: F401,F403
from .cluster import *  # noqa: F401,F403
from .draws import *  # noqa: F401,F403
from .files import *  # noqa: F401,F403
from .report import *  # noqa: F401,F403
from .runner import *  # noqa: F401,F403
from .tuning import *  # noqa: F401,F403

__all__ = (campaign.__all__ + cluster.__all__ + draws.__all__ + runner.__all__ + files.__all__
           + report.__all__ + tuning.__all__)
