"""polecal benchmarks: ``python -m bench`` runs them all; ``python -m bench NAME`` one.

Each ``bench/bench_<name>.py`` defines ``run(quick: bool = False) -> list[Result]``; every
result times the polecal code and a baseline in the same process and prints their ratio.
Results are recorded by hand in bench/RESULTS.md.
"""
