"""Fleet studies (issue 16): many buildings' virtual experiments as tasks on Dask distributed,
and the aggregate flexibility a DSO sees.

* ``spec`` — the fleet specification (YAML, ``StrictModel``: unknown keys refused, every problem
  as ``<yaml.path> (line N): …``): explicit buildings and a seeded generator (``generator``)
  drawing them from distributions;
* ``materialise`` — each building's full site, twin and scenario configuration and its input
  tables (the shipped 2021 profiles scaled and shifted), as files saved for reproducibility;
* ``building`` — one building's experiment (the controllers of ``simulate --compare``), with the
  production envelope of its MPC cycle at the chosen instants; runs on a Dask worker;
* ``runner`` — the Dask client (a ``LocalCluster`` by default, any scheduler by address),
  bounded submission, results streamed as they finish, resumable (records keyed by building
  id and configuration hash, written atomically);
* ``store`` — the records and the results table (``results.csv``);
* ``aggregate`` — the fleet's envelope (the sum of the buildings' energy bounds, power limits
  and bands, one ``FlexEnvelope``) and the pro-rata disaggregation of a request;
* ``report`` — ``report.md`` with histograms and the aggregate envelope's figures.

Layer ``fleet`` sits above ``simulation`` and below ``app``: it runs simulation experiments
but imports no adapters; the composition root (``app.fleet_cmd``) hands it the field-device
factory (``app.wiring.memory_field``).
"""
