"""``atm4d study STUDY.toml``: a grid of ``plan``, ``swarm`` or ``traffic`` runs, resumable, with
one tidy table and a figure per metric (docs/study.md).

:mod:`~atm4d.study.spec` reads and checks the study file and expands its grid into cells;
:mod:`~atm4d.study.cells` runs one cell through the public API (:mod:`atm4d.api`);
:mod:`~atm4d.study.store` keeps the finished cells (``OUT/cells.jsonl``);
:mod:`~atm4d.study.runner` runs the missing ones here, in a process pool or on Dask;
:mod:`~atm4d.study.table` and :mod:`~atm4d.study.figures` write what they give.
"""
