"""The application layer: command line, scene runner, reports and benchmark.

The command line (:mod:`.cli`) and what it runs: scenes (:mod:`.runner`, :mod:`.video`), the validation,
speed and stability tables, and the benchmark (:mod:`.bench`).
"""
