"""Benchmarks of bilinear_aod against a peer, measured side by side in one run.

Run ``make bench`` or ``bilinear-aod bench [--quick] [--only NAME ...]`` from the source
checkout; the full run writes ``bench/results.md``. Each benchmark module has
``run(scale, cache) -> list[Row]`` (see :mod:`bench._harness`); :mod:`bench.suite` lists them.
Benchmarks measure and report, they assert nothing (``tests/test_bench_smoke.py`` only runs
each once at the ``tiny`` scale).
"""
