"""Design studies on the twin: parameter sweeps and the optimiser, on a process pool or a Dask cluster."""
