# A sandwich-study participant session (reach_drake.task_scenario.SandwichScenario):
# calibration (the calibration scenario's keys, see calibration.yaml) then the task.
# `reach-drake study sandwich` reads this file by default and sets, per participant,
# participant.index / band_tension / strength_scale and sensor.seed; every key is
# optional and an unknown key or a wrong type is an error naming the key.

plant_config:
  time_step: 0.004
  # SAP: the Panda's hand-item welds (grasps) are SAP constraints.
  discrete_contact_approximation: lagged

participant:
  source: population
  seed: 1000003

session:
  num_queries: 20            # calibration queries from a uniform prior

panda:
  # Gripper straight down, so a welded item hangs upright; a held item makes the tcp
  # sag ~1.5 cm (not in the controller's model): arrival within 3 cm.
  approach_tilt: 1.5707963267948966
  arrival_tolerance: 0.03

task:
  period: 0.04
  approach_height: 0.15      # m above an item's centre before descending / after lifting
  release_height: 0.02       # m of the item's bottom above the table when released
  grasp_tolerance: 0.03      # m, tcp to item centre for the weld to switch on
  motion_timeout: 10.0       # s per Panda motion
  release_settle: 0.3        # s
  max_attempts: 3
  reach_tolerance: 0.05      # m, judged hand (FK of the mean measured posture) to goal
  hold_time: 0.4
  settle_time: 0.6
  peak_speed: 3.0
  min_duration: 0.4
  hand_above_item: 0.03      # m, hand goal above the item's top
  rest_tolerance_deg: 10.0
  rest_timeout: 3.0

visualization:
  publish_period: 0.1        # s per recorded frame (a whole participant is ~5 min)
