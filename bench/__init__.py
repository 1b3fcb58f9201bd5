"""polecal benchmarks: ``python -m bench`` runs them all; ``python -m bench NAME`` one.

Each ``bench/bench_<name>.py`` defines ``run(quick: bool = False) -> list[Result]``; every
result times the polecal code and a baseline in the same process and prints their ratio.
Each run writes the benchmark's section of bench/RESULTS.md (:func:`bench.common.write_section`).
"""
