"""Datasets: configs, frame plans, shards and manifests, executors (local, Dask), export and validation."""
