# The ARAT study (reach_drake.studies.arat.AratScenario): `reach-drake study arat` reads
# this file by default (--scenario FILE for another). Every key is optional; an unknown
# key or a wrong type is an error naming the key. Lengths in m (world frame), angles of
# the clinical edge in degrees, tensions as multipliers of the default band.

plant_config:
  time_step: 0.004
  discrete_contact_approximation: lagged

model: null                  # the shipped latent model

# Generated test users (population indices of population_seed), all at one strength; one
# whose contraction removes no cube spot is recorded as "untestable" and left out.
participants: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
population_seed: 1000003
strength_scale: 0.7

# The shelf (models/shelf.sdf: board 0.37 m above the table, 0.30 x 0.80 m), welded here.
shelf_position: [0.55, -0.25, 0.72]
# Arm-shelf contact: off (the straight joint-space reach from rest cannot go around the
# board, which is at shoulder height in front of the person; with it on, no shelf spot
# is reached and most forward reaches stop at the board).
arm_shelf_contact: false

# Candidate cube spots: grids [start, stop, step] on the table top and the shelf board;
# per participant up to n_contracting spots realised reachable at the first tension and
# not at the last, each with its nearest spot reachable at every tension.
spots:
  table_x: [0.25, 0.85, 0.05]
  table_y: [-0.80, 0.30, 0.05]
  shelf_x: [0.42, 0.68, 0.04]
  shelf_y: [-0.62, 0.12, 0.05]
  n_contracting: 6
  max_tries: 24
  hand_above: 0.03           # hand goal above the cube's top

# Band tension per block of trials (it must rise).
schedule:
  tensions: [1.0, 6.0]
  trials: [4, 8]

sensor_rate: 30.0            # Hz
sensor_noise_deg: 2.5
sensor_latency: 0.1          # s

# The belief: pool_grid_n^4 candidate queries, every bank_stride-th embedding.
pool_grid_n: 8
bank_stride: 1
belief_method: fast
belief_tail_table: true      # the pool's table of the likelihood's tails: faster updates, the
                             # same results; false saves its 8 N M bytes (328 MB here)
calibration_queries: 20      # at the first tension, from a uniform prior
queries_on_failure: 3
max_attempts: 3              # cube attempts per trial
forgetting: 0.8              # the adaptive method's lambda (after calibration)

reach_tolerance: 0.05        # m, hand (FK of the mean measured posture) to goal
query_tolerance_deg: 3.0
hold_time: 0.4
settle_time: 0.6
rest_time: 1.2               # s at rest before each attempt, at least ...
rest_tolerance_deg: 10.0     # ... and until every measured joint is this close to rest,
rest_timeout: 3.0            # s, at most (as the calibration coordinator)
peak_speed: 3.0
min_duration: 0.4

# The Panda that moves the cube (reach_drake.systems.panda.PandaControllerConfig; the
# shelf's board and posts are added to its keep-out boxes). Base: the scene's default, on
# the table's far side facing the person (1.10, -0.20), beyond the shelf: every shelf spot
# is 0.42-0.68 m in front of it, above its shoulder, where a top-down grasp is easy; the
# table spots it cannot serve (under the board, behind it, too far) are excluded up front.
panda:
  base_xyz: [1.10, -0.20, 0.72]
  base_yaw: 3.141592653589793
  approach_tilt: 1.5707963267948966   # gripper straight down: the welded cube hangs upright
  arrival_tolerance: 0.03
  tcp_clearance: 0.02                 # the carried cube's centre: half height less 5 mm
  cartesian_steps: 5                  # straight-line descents beside the board
robot:
  approach_height: 0.15      # m above the cube's centre before descending / after lifting
  transit_z: null            # lowest carry height; null: above the shelf spots' approach
  release_height: 0.02       # m of the cube's bottom above its support when released
  grasp_tolerance: 0.03      # m, tcp to cube centre for the weld to switch on
  motion_timeout: 10.0       # s per Panda motion
  release_settle: 0.3        # s
  placement_tolerance: 0.02  # m, cube at rest to the planned spot for a move to succeed
  park_xyz: [0.85, -0.20, 1.30]  # tcp while the person reaches

# --quick (the test suite's run): one participant, a 500-member bank, short schedule.
quick:
  participants: [1]
  bank_stride: 20
  calibration_queries: 8
  trials: [2, 3]
  n_contracting: 2
  max_tries: 8
  spot_step: 0.10
