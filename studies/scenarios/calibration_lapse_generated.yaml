# diagrams/calibration.yaml with the coin lapse 0.05 also for a generated participant
# (belief.lapse: 0.05): the Diagram's default before the lapse became a real
# participant's only (README "A lapse for real participants only"). A real participant
# is unchanged (belief.lapse_real 0.05, miss). Every key left out is the default
# scenario's (tests/test_scenario.py checks that diagrams/calibration.yaml states the
# defaults).

belief:
  lapse: 0.05
