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
  # Lapse rate for a generated participant (BeliefConfig.lapse): the chance that an
  # outcome is a lapse whatever the envelope. 0 (the paper's Eq. 2): a generated person
  # comes from the bank's own population and its simulated reaching misses almost no
  # target inside its envelope; 0.05 measured no gain for them (Diagram 0.700 vs 0.694
  # without; bench active out of distribution 0.466 vs 0.495 without; README "A lapse for
  # real participants only").
  lapse: 0.0
  # Which outcomes a lapse produces (BeliefConfig.lapse_mode): coin (successes and
  # failures, lapse / 2 each) or miss (failures only: the person may miss a target
  # they can reach, never reach one beyond their range of motion).
  lapse_mode: coin
  # Lapse rate for a real participant (participant.source: real; null: lapse). 0.05
  # (Wichmann & Hill 2001's range, not tuned): a real envelope is not in the bank, and
  # the lapse raised the real arms' final IoU in the Diagram (0.230 -> 0.319; README
  # "A lapse rate in the likelihood").
  lapse_real: 0.05
  # Lapse mode for a real participant (null: lapse_mode). miss raised the default
  # method on the real arms in bench active (20 queries +0.011 [+0.007, +0.014], 100
  # queries +0.067; the latent bank alone too) and in the Diagram (0.482 -> 0.504 with
  # the references, 0.116 -> 0.180 without; README "A miss-only lapse").
  lapse_mode_real: miss
  # The pool's table of the likelihood's tails (BeliefConfig.tail_table): faster updates,
  # the same results; false saves its memory (8 bytes x embeddings x candidates).
  tail_table: true

references:
  # Reference users (reach_drake.references): compositional fits of real envelopes and
  # perturbations of them, added to the latent model's embeddings in the belief's bank.
  enabled: false
  # ... and whenever the participant is a real recording (source: real), even with
  # enabled: false (measured to help real arms; README "Reference users").
  for_real_participants: true
  file: null                # relative: to this file's folder; null = the shipped
                            # reach_drake/data/references.npz (the four shared arms, each
                            # read by name and through the toolbox's convention: README
                            # "Both readings of the references")
  per_reference: 500
  seed: 0
  exclude_subjects: []      # a real participant's own person is always left out
  # SD [deg] of each copy's whole-boundary level shift (the pattern reaching uniformly
  # further or less far); null = references.DEFAULT_LEVEL_DEG (12, from the spread of
  # adults' shoulder limits, Gill et al. 2020; 0 = the bank before it; README
  # "A level shift of the references").
  level_deg: null
  # Acquisition while the references are in the bank (null: belief.acquisition). BALD
  # beat the gated entropy with the references in bench active (generated users in and
  # out of distribution, paired CIs above 0; real arms +0.04) and in the Diagram on real
  # arms (0.398 -> 0.430); with the latent bank alone it lowered the Diagram's generated
  # participants (0.700 -> 0.678), so they keep entropy (README "BALD with the references").
  acquisition: bald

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
