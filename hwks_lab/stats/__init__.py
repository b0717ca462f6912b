"""Pure array statistics of cohort studies (no disk, no Dask)."""
