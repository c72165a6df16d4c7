# diagrams/calibration.yaml with the coin lapse also while the reference users are in
# the bank (references.lapse_mode: null keeps belief.lapse_mode, coin): the Diagram's
# default before the miss-only lapse (README "A miss-only lapse"). Every key left out is
# the default scenario's (tests/test_scenario.py checks that diagrams/calibration.yaml
# states the defaults).

references:
  lapse_mode: null
