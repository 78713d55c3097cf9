"""Rubber membranes: incompressible hyperelastic laws, their fit to test data, Treloar's classical data.

Modules: :mod:`~msmtn_mj.rubber.laws`, :mod:`~msmtn_mj.rubber.fitting`, :mod:`~msmtn_mj.rubber.treloar`;
see ``docs/rubber.md``.
"""

from msmtn_mj.rubber.fitting import LAW_NAMES, FitReport, fit, fit_errors
from msmtn_mj.rubber.laws import (
    TESTS,
    Gent,
    Law,
    MooneyRivlin,
    NeoHookean,
    Ogden,
    homogeneous_stretches,
    law_from_dict,
    law_to_dict,
    nominal_stress,
    power_sum,
)

__all__ = [
    "LAW_NAMES",
    "TESTS",
    "FitReport",
    "Gent",
    "Law",
    "MooneyRivlin",
    "NeoHookean",
    "Ogden",
    "fit",
    "fit_errors",
    "homogeneous_stretches",
    "law_from_dict",
    "law_to_dict",
    "nominal_stress",
    "power_sum",
]
