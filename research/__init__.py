"""The researcher's tools beside the daemon: ``scorbotctl compare``, ``sweep`` and ``export``.

Offline only: they run the daemon's loop on the simulated clock (daemon.simulate) or read run
directories, and nothing in ``daemon``, ``controller``, ``drivers`` or ``config`` imports them.
Their heavier libraries (dask.distributed, pyarrow, mcap: the ``research`` extra) are imported
inside the functions that need them, so ``scorbotd`` never loads them (tests/test_import_isolation.py).
"""
