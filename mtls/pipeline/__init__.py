"""Where files meet algorithms: input catalogues, batch jobs, local or Dask execution, resume."""
