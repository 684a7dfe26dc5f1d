"""The recognizer's parameters: declared once (:data:`PARAMETERS`), validated in one place.

``config/recognizer.yaml`` carries the same defaults (a test checks). What needs a new engine
(model, post-processing) is in :data:`ENGINE_PARAMETERS`; the rest the node applies live.
"""
from __future__ import annotations

from typing import Any

from cf_recognition.core.fixture import FixturePose
from cf_recognition.core.pairing import (
    DEFAULT_MAX_POSE_AGE_S,
    PAIR_EXACT,
    PAIRING_MODES,
    PoseSampler,
    StampPairer,
)
from cf_recognition.errors import FeatureError
from cf_recognition.names import DEFAULT_DWELL_TIME_S, FIXTURE_TOPIC, SMOOTHING_CHOICES
from cf_recognition.ros.node_params import Param, ParameterError, check_settings

MISSING_MODEL = ('parameter model_path is empty: pass --ros-args -p model_path:=MODEL.npz '
                 '(a model written by `cf-recognition train`)')

#: every parameter of the node; config/recognizer.yaml carries the same defaults
PARAMETERS: tuple[Param, ...] = (
    Param('model_path', '', 'Model file written by `cf-recognition train` (.npz). Required. '
          'Setting it loads the new file; if that fails the change is refused and the old '
          'model stays.'),
    Param('pairing', PAIR_EXACT, "How wrench and pose are put together: 'exact' (one-to-one by "
          "stamp within pair_tolerance_s: the FRI), 'nearest' (each wrench takes the pose of "
          "the closest stamp within pair_tolerance_s) or 'hold' (each wrench takes the pose "
          'interpolated at its stamp between the poses around it: sensors of their own rates '
          'and clocks).', choices=PAIRING_MODES),
    Param('pair_tolerance_s', 0.0005, 'Largest wrench/pose stamp difference still paired (s); '
          '0 = identical stamps only. Keep it below half the sample period (exact) or half '
          'the pose period (nearest).', range=(0.0, 0.5)),
    Param('max_pose_age_s', DEFAULT_MAX_POSE_AGE_S, "pairing=hold: a wrench whose newest "
          'earlier pose is older than this is stale (counted, not published), and no pose is '
          'interpolated across a longer gap between poses (s).', range=(0.0001, 10.0)),
    Param('stale_timeout_s', 0.5, 'A stream silent for this long is stale: nothing is '
          'published and /diagnostics says so (s).', range=(0.001, 60.0)),
    Param('max_pending', 16, 'Messages per stream kept waiting for their partner.',
          read_only=True, range=(1, 1000)),
    Param('quaternion_norm_tol', 1e-3, 'Largest | |q| - 1 | of an accepted pose quaternion.',
          range=(0.0, 0.5)),
    Param('expected_wrench_frame', '', 'Required header.frame_id of fri/wrench; empty = any.'),
    Param('expected_pose_frame', '', 'Required header.frame_id of fri/pose; empty = any.'),
    Param('qos_depth', 100, 'History depth of the sensor-data subscriptions: what waits while '
          'the node is busy (during a model reload, for example).',
          read_only=True, range=(1, 1000)),
    Param('publish_values', True, 'Also publish ~/log_likelihoods and ~/posterior.'),
    Param('smoothing', 'none', "Temporal smoothing of the posterior: 'none' or 'hmm' (a sticky "
          'HMM over the CFs).', choices=SMOOTHING_CHOICES),
    Param('dwell_time_s', 0.0, 'Expected time a CF lasts, for smoothing=hmm (s); 0 = the '
          "model's (the mean CF duration in its training data, stored by the trainer), or "
          f'{DEFAULT_DWELL_TIME_S:g} s if it has none.', range=(0.0, 3600.0)),
    Param('reject_unknown', False, "Publish 'unknown' when no CF explains the sample and for "
          "the first samples after each change of the winner (the model's switch hold); needs "
          'a model with rejection thresholds.'),
    Param('diagnostics_period_s', 1.0, 'Period of the /diagnostics status (s).',
          read_only=True, range=(0.05, 60.0)),
    Param('warn_throttle_s', 5.0, 'At most one bad-message warning per this many seconds.',
          range=(0.0, 3600.0)),
    Param('fixture_pose', (), "The stand's pose for a fixture-relative model: x, y, z, qx, qy, "
          'qz, qw in the pose frame; empty = none (then the fixture topic or registration).'),
    Param('fixture_topic', FIXTURE_TOPIC, "Latched PoseStamped topic of the stand's pose "
          "(it overrides fixture_pose from its arrival on); '' = none.", read_only=True),
    Param('fixture_estimation', False, "Register the stand's pose online from the samples "
          '(fixture-relative models): used once locked, published on ~/fixture_estimate.',
          read_only=True),
    Param('fixture_wait_s', 2.0, 'A fixture-relative model and no stand pose (no fixture_pose, '
          'nothing on fixture_topic) this long after activation: the training stand recorded '
          'in the model is assumed (a WARN in /diagnostics); a pose that arrives later is used '
          "from the next sample on (s). Without fixture_topic it is assumed at once.",
          read_only=True, range=(0.0, 3600.0)),
    Param('managed', False, 'Run as a managed (lifecycle) node: start unconfigured and wait '
          'for configure/activate through the lifecycle services.', read_only=True),
)
PARAMETER_DEFAULTS = {p.name: p.default for p in PARAMETERS}
BY_NAME = {p.name: p for p in PARAMETERS}
#: parameters whose change needs a new recognition engine (model or its post-processing)
ENGINE_PARAMETERS = ('model_path', 'smoothing', 'dwell_time_s', 'reject_unknown')


def validate_settings(settings: dict[str, Any], require_model: bool = True) -> None:
    """Check a complete set of parameter values; raise ParameterError naming the bad one.

    ``require_model=False``: an empty ``model_path`` is accepted (an unconfigured managed
    node, whose model is given before *configure*).
    """
    check_settings(PARAMETERS, settings)
    if require_model and not settings['model_path']:
        raise ParameterError(MISSING_MODEL)
    fixture_from_settings(settings)


def fixture_from_settings(settings: dict[str, Any]) -> FixturePose | None:
    """The ``fixture_pose`` parameter as a FixturePose (None when empty)."""
    values = list(settings['fixture_pose'])
    if not values:
        return None
    try:
        return FixturePose.from_values(values, 'fixture_pose')
    except FeatureError as err:
        raise ParameterError(str(err)) from err


def make_pairer(settings: dict[str, Any]) -> StampPairer | PoseSampler:
    """The pairer of ``settings['pairing']`` (see :mod:`cf_recognition.core.pairing`)."""
    tolerance_ns = s_to_ns(settings['pair_tolerance_s'])
    stale_ns = s_to_ns(settings['stale_timeout_s'])
    if settings['pairing'] == PAIR_EXACT:
        return StampPairer(tolerance_ns, stale_ns, max_pending=settings['max_pending'])
    return PoseSampler(settings['pairing'], tolerance_ns, s_to_ns(settings['max_pose_age_s']),
                       stale_ns, max_pending=settings['max_pending'])


def s_to_ns(seconds: float) -> int:
    return int(round(seconds * 1e9))
