"""The benchmark harness of ``msmtn-mj bench``: one settings class, one settle, one quiet MuJoCo, one bisection.

What a run is set to and the machine (:mod:`.settings`, also :class:`~msmtn_mj.bench.settings.Quiet`, MuJoCo's
warnings collected), the speed-accuracy trade of every model (:mod:`.trade`, with the one settle
:func:`~msmtn_mj.bench.trade.settle`; its cases :mod:`.cases`, the implicit step's solver and memory :mod:`.memory`,
native scaling :mod:`.scale`, single rows :mod:`.rows`), against the truth
(:mod:`.truth`: :mod:`.truth_cases`, :mod:`.truth_patch`, :mod:`.truth_ring`, :mod:`.truth_rubber`,
:mod:`.truth_report`), in MuJoCo Warp's batched worlds (:mod:`.warp`), and the plain-text tables of the reports and the
command line (:mod:`.tables`). The bisection of a stable timestep is
:func:`msmtn_mj.runtime.stability.bracket_stable_timestep`. ``import msmtn_mj`` does not import it.
"""
