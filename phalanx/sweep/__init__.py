"""Parameter sweeps: many lock-step runs of one scenario, one table row per run.

:mod:`phalanx.sweep.spec` reads a sweep file and expands it into runs;
:mod:`phalanx.sweep.runner` maps :func:`phalanx.api.run` over them on any
``concurrent.futures.Executor`` (a local process pool, or a Dask cluster's executor) and keeps
the table; :mod:`phalanx.sweep.table` reads it back and aggregates over seeds.
"""
