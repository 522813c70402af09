"""Distribution of Goral's jobs over Dask workers (lands with the farm issue)."""
