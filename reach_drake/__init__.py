"""reach_drake: active estimation of human joint-space reachability on Drake.

Reference implementation of "Knowing When Not to Help: Active Estimation of Human
Reachability for Just-Right Robot Assistance". The math (field, population, latent,
belief) never imports Drake; the Drake systems live in :mod:`reach_drake.systems`.
"""

__version__ = "0.1.0"
