"""Names shared by every layer (a leaf module: it imports nothing of the package).

Topic names are relative (the nodes resolve them in their namespace); a bag written by
``ros2 bag record`` or the recorder holds them fully qualified (:data:`BAG_WRENCH_TOPIC`, ...).
"""
from __future__ import annotations

#: the FRI-like input streams (geometry_msgs/WrenchStamped, geometry_msgs/PoseStamped)
WRENCH_TOPIC = 'fri/wrench'
POSE_TOPIC = 'fri/pose'
#: the simulator's ground-truth CF (std_msgs/String)
LABEL_TOPIC = 'sim/contact_formation'
#: the stand's pose in the base frame (geometry_msgs/PoseStamped, latched)
FIXTURE_TOPIC = 'sim/fixture_pose'
#: the recognizer's outputs, relative to the node (``~/...``)
RECOGNIZER_NODE = 'recognizer'
CF_OUTPUT = 'contact_formation'
LOG_LIKELIHOODS_OUTPUT = 'log_likelihoods'
POSTERIOR_OUTPUT = 'posterior'
#: the same as numbers (sensor_msgs/JointState: name = CFs, position = values), stamped
CF_STAMPED_OUTPUT = 'contact_formation_stamped'
LOG_LIKELIHOOD_VALUES_OUTPUT = 'log_likelihood_values'
POSTERIOR_VALUES_OUTPUT = 'posterior_values'

#: the default topics as they appear in a bag (fully qualified)
BAG_WRENCH_TOPIC = '/' + WRENCH_TOPIC
BAG_POSE_TOPIC = '/' + POSE_TOPIC
BAG_LABEL_TOPIC = '/' + LABEL_TOPIC
BAG_FIXTURE_TOPIC = '/' + FIXTURE_TOPIC

#: frame ids of the FRI-like streams: the wrench in the tool frame, the tool's pose in the base
WRENCH_FRAME = 'tool'
POSE_FRAME = 'base'

#: label of the transitions between CFs: kept in bags, left out of training by default
OTHER = 'other'
#: the decision for a sample no CF explains (rejected, or -inf for every CF)
UNKNOWN = 'unknown'

#: temporal smoothing of the decisions: per sample (the paper) or a sticky HMM
SMOOTHING_CHOICES = ('none', 'hmm')
#: expected CF dwell time of the HMM when neither the user nor the model gives one (s)
DEFAULT_DWELL_TIME_S = 2.0
