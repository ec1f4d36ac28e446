"""Studies at scale: parameter sweeps and Monte Carlo over many independent runs.

``hydrocascade sweep SPEC.toml`` (docs/studies.md) reads a study spec, builds and
validates one configuration per sample, runs the samples on local worker processes or
on a Ray cluster and writes one row per sample into ``results.parquet`` (and
``results.csv``); ``hydrocascade sweep-plot`` draws figures from that table.

* :mod:`~hydrocascade.studies.spec`: the spec, its validation, the design and the seeds
  (:func:`load_study`, :class:`Study`, :class:`Sample`, :class:`Parameter`);
* :mod:`~hydrocascade.studies.execution`: running the samples (the process pool of
  :func:`hydrocascade.batch.process_pool` or Ray), the journal and resuming, the
  progress line (:func:`run_study`, :func:`run_sample`);
* :mod:`~hydrocascade.studies.results`: the results table, its columns, Parquet and CSV
  (:func:`read_results`, :func:`write_table`); the per-run statistics it holds are
  :mod:`hydrocascade.analysis`'s;
* :mod:`~hydrocascade.studies.plot`: the figures (``sweep-plot``, ``[[plot]]`` tables).

The modules depend one way: results <- spec <- execution -> plot -> results.

::

    from hydrocascade.studies import load_study, read_results, run_study

    res = run_study(load_study("studies/gain_map.toml"), "runs/sweeps/gain_map", jobs=2)
    cols, meta = read_results(res.out)
"""

from .execution import BACKENDS, LOGS, Progress, SweepResult, run_sample, run_study
from .results import flatten, read_results, run_columns, write_table
from .spec import DISTRIBUTIONS, TARGETS, Parameter, Sample, Study, load_study, load_study_text

__all__ = ["Parameter", "Study", "Sample", "load_study", "load_study_text", "run_study",
           "run_sample", "SweepResult", "Progress", "read_results", "write_table", "flatten",
           "run_columns", "TARGETS", "DISTRIBUTIONS", "LOGS", "BACKENDS"]
