# diagrams/calibration.yaml without the lapse rate (belief.lapse 0, the paper's Eq. 2):
# the Diagram's default before this release (README "A lapse rate in the likelihood").
# A calibration session in the study Diagram (reach_drake.scenario.Scenario).
# `reach-drake calibrate` reads this file by default; every key is optional (left out:
# the dataclass default; an empty file is all defaults) and an unknown key or a wrong
# type is an error naming the key. Relative paths (model, participant.data_dir,
# references.file) are relative to the folder of this file, not the working directory.

simulator_config:
  # Every system is discrete; run as fast as possible.
  target_realtime_rate: 0.0
  publish_every_time_step: false

plant_config:
  # The scene's step: the controllers (0.02 s) and the coordinator (0.04 s) are
  # multiples of it.
  time_step: 0.004
  # SAP with the lagged convex approximation (Drake's default); the deprecated TAMSI
  # is refused. Real-time factor: README.
  discrete_contact_approximation: lagged

# Latent model checkpoint (relative: to this file's folder); null = the shipped
# reach_drake/data/default_model.pt.
model: null

participant:
  # population | ood (generated test users) | real (learning-rom envelope).
  source: population
  index: 0
  seed: 1000003
  # For source: real.
  envelope: ROM_Subject0_impairedR_Active
  # Folder of learning-rom .mat files (relative: to this file's folder); null =
  # $REACH_DRAKE_DATA_DIR, else ../shared/data/learning_rom of the working directory or
  # of the source checkout (reach_drake.envelopes.default_data_dir).
  data_dir: null
  strength_scale: 1.0
  band_tension: 1.0

sensor:
  rate: 30.0          # Hz
  noise_std_deg: 2.5
  latency: 0.1        # s
  seed: 0

belief:
  gamma: 0.05         # rad
  eta: 0.5
  delta: 0.3          # rad; null disables the entropy gate
  min_distance: 0.1   # normalised joint units
  acquisition: entropy
  method: fast
  lapse: 0.0          # no lapse (BeliefConfig.lapse)
  lapse_real: 0.0     # nor for a real participant

references:
  # Reference users (reach_drake.references): compositional fits of real envelopes and
  # perturbations of them, added to the latent model's embeddings in the belief's bank.
  enabled: false
  # ... and whenever the participant is a real recording (source: real), even with
  # enabled: false (measured to help real arms; README "Reference users").
  for_real_participants: true
  file: null                # relative: to this file's folder; null = the shipped
                            # reach_drake/data/references.npz
  per_reference: 500
  seed: 0
  exclude_subjects: []      # a real participant's own subject is always left out
  acquisition: null         # belief.acquisition (entropy) with the references too, as measured

pool:
  grid_n: 8                 # candidates: cell centres of the 8^4 grid ...
  presentable_only: true    # ... whose hand position the Panda can present
  max_reach: 0.93           # m from the Panda's shoulder
  min_target_height: 0.02   # m above the table top
  clear_path: true          # ... and whose straight path from rest keeps the arm clear of the table

session:
  num_queries: 20
  max_unpresented: 20
  period: 0.04              # s
  # Each attempt is judged once, settle_time after the planned reach duration
  # max(min_duration, 1.875 max|dq| / peak_speed): reached when the mean measured
  # posture of the last hold_time s is within tolerance_deg of the query on every joint.
  tolerance_deg: 3.0
  hold_time: 0.4            # s
  settle_time: 0.6          # s
  peak_speed: 3.0           # rad/s, the participant's reach speed (motor controller)
  min_duration: 0.4         # s, the participant's shortest reach (motor controller)
  present_timeout: 10.0     # s
  rest_tolerance_deg: 10.0
  rest_timeout: 3.0         # s
  target_offset: [0.0, 0.0, 0.0]   # m, p_WTarget = p_WHand(q) + offset

visualization:
  meshcat: false
  record: false
  publish_period: 0.05        # s per recorded frame of the scene
  reachability_period: 0.1    # s
