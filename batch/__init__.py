"""The batch service: recordings analysed or searched for missing physics on a
Dask cluster, one task each, with a results table that a rerun resumes.

:mod:`batch.tasks` is what a worker runs on one recording; :mod:`batch.table`
keeps the rows (Parquet and CSV, a journal, each result's JSON);
:mod:`batch.run` finds the recordings and sends them to Dask.  The CLI's
``ergorig batch`` and the study's analysis both go through :func:`run_batch`.
"""

from batch.run import run_batch

__all__ = ["run_batch"]
