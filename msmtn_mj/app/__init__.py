"""The application layer: the command line and the commands that are not benchmarks.

The command line (:mod:`.cli`) and what it runs: scenes (:mod:`.runner`, :mod:`.video`), the validation,
speed and stability tables; the benchmarks are :mod:`msmtn_mj.bench`.
"""
