# diagrams/calibration.yaml with a miss-only lapse also for a generated participant
# (belief.lapse 0.05, belief.lapse_mode: miss): a lapse makes a reachable target fail,
# never an unreachable one succeed (README "A miss-only lapse"). Every key left out is
# the default scenario's (tests/test_scenario.py checks that diagrams/calibration.yaml
# states the defaults).

belief:
  lapse: 0.05
  lapse_mode: miss
