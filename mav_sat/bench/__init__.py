"""Benchmarks: each module is one ``tools/bench_*.py`` (or ``tools/companion_cpu.py``), a
``main(argv)`` that measures, prints and stores its figures under ``results/``
(:mod:`mav_sat.experiments.harness.provenance`)."""
