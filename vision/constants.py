"""Tolerances and factors more than one vision stage uses, each with its reason (a stage's own thresholds are
named beside their use: :mod:`vision.measure`, :mod:`vision.segment`, :mod:`vision.edges`, ...).

A leaf module: it imports nothing of ours.
"""

#: A normal distribution's standard deviation per median absolute deviation (1 / Phi^-1(3/4)): the robust
#: spreads of edge scatter, residuals and image noise are MAD * this, so that they read as sigmas.
MAD_TO_SIGMA = 1.4826
