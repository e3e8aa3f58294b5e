"""Monte Carlo campaigns: dispersed runs of one scenario, resumable, comparing selectors.

Built on the harness's `run_one`; the harness never imports this package.

- `sim.campaign.run`: `run_campaign` (the steps of a campaign), `preflight`,
  `CampaignResult`, `format_summary`;
- `sim.campaign.dispersions`: what varies from run to run (`sample_run`, `truth_of`);
- `sim.campaign.records`: a run's record, its checks and error classes;
- `sim.campaign.store`: the campaign folder, its lock, `load_campaign`, resuming;
- `sim.campaign.worker`: one run as a task (`execute_run`, `keep_or_drop`);
- `sim.campaign.executors`: where runs execute (the registry of executors);
- `sim.campaign.dispatch`: flying tasks on an executor;
- `sim.campaign.signals`: stopping cleanly on SIGINT and SIGTERM;
- `sim.campaign.progress`: the progress bar and its ETA;
- `sim.campaign.rows`: ``results.parquet``;
- `sim.campaign.report`, `sim.campaign.plots`: ``report.html``;
- `sim.campaign.stats`: Wilson intervals and the success table;
- `sim.campaign.bench`: runs per minute on each executor.

The package imports none of them: worker processes import `sim.campaign.executors`
before their thread settings are made (`sim.campaign.executors.init_worker`), so that
numeric libraries load after them.
"""
