# Parameters of the recognizer node (ros2 run cf_recognition recognizer --ros-args
# --params-file config/recognizer.yaml -p model_path:=MODEL.npz). Defaults equal the node's
# declared defaults (test_recognizer_node checks); read_only ones cannot change at run time.
# Keyed '/**/recognizer': the node named recognizer in any namespace takes these (a plain
# 'recognizer:' key would reach /recognizer only).
/**/recognizer:
  ros__parameters:
    # Model written by `cf-recognition train`. Required. Setting it at run time reloads;
    # a file that does not load is refused and the old model stays.
    model_path: ''
    # Wrench/pose pairing: 'exact' (one-to-one by stamp: the FRI), 'nearest' (each wrench
    # takes the closest pose within pair_tolerance_s) or 'hold' (each wrench takes the pose
    # interpolated at its stamp: a wrist F/T sensor, a pose from joint states or TF).
    pairing: 'exact'
    # Largest stamp difference still paired (s); below half the sample period (exact) or
    # half the pose period (nearest).
    pair_tolerance_s: 0.0005
    # hold: a wrench whose last pose is older is stale (counted, not published); no pose is
    # interpolated across a longer gap (s).
    max_pose_age_s: 0.05
    # A stream silent this long is stale: nothing is published, /diagnostics says so (s).
    stale_timeout_s: 0.5
    # Messages per stream waiting for their partner (read_only).
    max_pending: 16
    # Largest | |q| - 1 | of an accepted pose quaternion.
    quaternion_norm_tol: 0.001
    # Required frame ids; empty accepts any (the simulator uses 'tool' and 'base').
    expected_wrench_frame: ''
    expected_pose_frame: ''
    # History depth of the sensor-data (best-effort) subscriptions (read_only): what waits
    # while the node is busy (a model reload takes 10-30 ms: 30 samples at 1 kHz).
    qos_depth: 100
    # Also publish the per-CF values, stamped with the input sample's stamp:
    # ~/posterior_values and ~/log_likelihood_values (sensor_msgs/JointState: name = the CFs,
    # position = the values; plot /recognizer/posterior_values/position[i]) and, as text for
    # one more release, ~/posterior and ~/log_likelihoods (DiagnosticArray). Always published:
    # ~/contact_formation (String) and ~/contact_formation_stamped (JointState: name = [CF],
    # position = [its index in the model's labels, -1 = unknown]).
    publish_values: true
    # Temporal smoothing: 'none' (the paper: every sample on its own) or 'hmm'.
    smoothing: 'none'
    # Expected time a CF lasts, for 'hmm' (s); 0 = the model's (mean CF duration in its
    # training data), or 2 s if it has none.
    dwell_time_s: 0.0
    # Publish 'unknown' when no CF explains the sample and for the model's switch hold after
    # each change of the winner (model with rejection thresholds).
    reject_unknown: false
    # Period of the /diagnostics status (s, read_only).
    diagnostics_period_s: 1.0
    # At most one bad-message warning per this many seconds.
    warn_throttle_s: 5.0
    # The stand's pose for a fixture-relative model (trained with /sim/fixture_pose or
    # --fixture-pose): [x, y, z, qx, qy, qz, qw] in the pose frame; [] = none.
    fixture_pose: []
    # Latched PoseStamped topic of the stand's pose; '' = none (read_only).
    fixture_topic: 'sim/fixture_pose'
    # Register the stand online from the samples; used once locked (read_only).
    fixture_estimation: false
    # No stand pose (fixture_pose, fixture_topic) this long after activation: the training
    # stand recorded in the model is assumed (WARN in /diagnostics); a later pose wins from
    # the next sample on (s, read_only; without fixture_topic it is assumed at once).
    fixture_wait_s: 2.0
    # Managed (lifecycle) node: start unconfigured, configure/activate/deactivate/cleanup
    # through the lifecycle services (read_only).
    managed: false
