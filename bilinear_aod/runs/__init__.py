"""Orchestration: the runs that put the layers below together.

- :mod:`bilinear_aod.runs.graph_runs` -- the four node processes to a recorded bag
  (:func:`~bilinear_aod.runs.graph_runs.run_graph`), on a scene bag
  (:func:`~bilinear_aod.runs.graph_runs.replay`) or to collect behaviour bags
  (:func:`~bilinear_aod.runs.graph_runs.collect`);
- :mod:`bilinear_aod.runs.demo` -- the demo run and the dataset bootstrap.

The command line (:mod:`bilinear_aod.cli`) parses arguments, calls one of these and prints.
"""
