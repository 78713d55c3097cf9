"""Elastic models of a membrane: spring constants, spring forces and the FEM reference.

Elastic models of a membrane: spring constants (:mod:`.identification`), spring forces (:mod:`.forces`) and
the CST finite-element reference (:mod:`.fem`).
"""
