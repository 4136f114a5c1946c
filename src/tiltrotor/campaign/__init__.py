"""Many flights under sampled uncertainty on Dask: the plan, the Parquet store, the runner and
the summary and comparison tables."""
