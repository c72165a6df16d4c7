# diagrams/calibration.yaml with the coin lapse for every participant (belief.lapse 0.05
# for a generated one; belief.lapse_mode_real: null keeps belief.lapse_mode, coin): the
# Diagram's default before the miss-only lapse (README "A miss-only lapse"). Every key
# left out is the default scenario's (tests/test_scenario.py checks that
# diagrams/calibration.yaml states the defaults).

belief:
  lapse: 0.05
  lapse_mode_real: null
