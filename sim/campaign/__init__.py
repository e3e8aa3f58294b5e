"""Monte Carlo campaigns: dispersions, execution on local workers or Dask, the record
store, statistics and the HTML report. Built on the harness's `run_one`."""
