"""The project's benchmarks: ``python -m bench`` runs them all (see ``bench/__main__.py``);
each ``bench/bench_*.py`` also runs on its own and prints its figures."""
