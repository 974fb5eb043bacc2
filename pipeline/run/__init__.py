"""Running a batch for ``armpipe run``: the in-memory chain of stages, worker processes, a Dask cluster."""
