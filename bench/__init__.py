"""polecal benchmarks: ``python -m bench`` runs them all; ``python -m bench NAME`` one.

Each ``bench/bench_<name>.py`` defines ``run(quick: bool = False) -> list[Result]`` (or a
:class:`bench.common.Report`: the results and their tables); every result sets polecal against a
baseline run in the same process (the same number of tries) and prints their ratio.
Each run writes the benchmark's section of bench/RESULTS.md (:func:`bench.common.write_section`).
"""
