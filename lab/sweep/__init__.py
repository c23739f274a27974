"""Sweeps: one scenario over a grid of settings times a range of seeds, each run as `lab run` runs it.

* :mod:`lab.sweep.grid` -- ``--grid SECTION.KEY=V1,V2`` parsed, validated and expanded into cells x seeds,
  each run's resolved configuration and folder, and whether a folder already holds that run (resume);
* :mod:`lab.sweep.backends` -- where the runs execute: local processes or Ray tasks;
* :mod:`lab.sweep.report` -- ``sweep.csv``, ``sweep.json`` (per cell: mean, s.d., standard error, n) and figures;
* :mod:`lab.sweep.command` -- the ``lab sweep`` subcommand;
* :mod:`lab.sweep.bench` -- the speed-up and Ray-vs-local measurements of issue 20.
"""
