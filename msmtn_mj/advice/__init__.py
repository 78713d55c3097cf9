"""Advice: which model, integrator, timestep and mesh reach a tolerance at the lowest cost (:func:`advise`)."""

from msmtn_mj.advice.advise import Advice, advise, advise_membrane

__all__ = ["Advice", "advise", "advise_membrane"]
