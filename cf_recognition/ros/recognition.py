"""The recognizer's processing core, without ROS entities: serialized samples in, decisions out.

- :class:`Engine`: one loaded model and everything built from it for the hot path (the
  pipeline and the pre-serialized outputs), swapped as a whole on a reload;
- :class:`SamplePath`: the hot path: serialized message (a ``raw=True`` subscription) ->
  preallocated row (:func:`~cf_recognition.ros.ros_convert.read_wrench_cdr`) -> checks ->
  pairing -> ``engine.pipeline.step`` -> ``on_decided``; it keeps the per-sample counters
  (processed, invalid by reason and stream, latency) that /diagnostics reports.

The node (:mod:`cf_recognition.ros.recognizer_node`) owns the subscriptions and publishers and
hands this module the bytes; the only per-sample checks are finite values, the quaternion's
norm, the frame id (if one is expected), the stamp order and finite scores.
"""
from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from cf_recognition.core import model_io
from cf_recognition.core.fixture import FixturePose
from cf_recognition.core.pairing import (
    PAIR_EXACT,
    POSE,
    REJECT_BACKWARDS,
    REJECT_REPEATED,
    WRENCH,
    PoseSampler,
    StampPairer,
)
from cf_recognition.core.pipeline import RecognitionPipeline
from cf_recognition.errors import CFRecognitionError, FeatureError, ModelFileError
from cf_recognition.io.cdr import LabelledValuesCdr, NamedValuesCdr, string_cdr
from cf_recognition.names import UNKNOWN
from cf_recognition.ros.node_params import ParameterError
from cf_recognition.ros.recognizer_params import MISSING_MODEL, make_pairer, s_to_ns
from cf_recognition.ros.ros_convert import (
    INVALID_FRAME_ID,
    INVALID_MALFORMED,
    INVALID_NON_FINITE,
    INVALID_UNNORMALISED_QUATERNION,
    INVALID_ZERO_QUATERNION,
    read_pose_cdr,
    read_wrench_cdr,
)

#: a paired sample whose features or scores are not finite (NaN): there is no decision to
#: publish, so it is dropped (-inf for every CF is a decision: ``unknown``)
INVALID_SCORE = 'non_finite_score'
#: a fixture-relative model and no fixture pose yet (waiting for the fixture topic)
INVALID_NO_FIXTURE = 'no_fixture_pose'
INVALID_REASONS = (INVALID_NON_FINITE, INVALID_ZERO_QUATERNION, INVALID_UNNORMALISED_QUATERNION,
                   INVALID_FRAME_ID, REJECT_BACKWARDS, REJECT_REPEATED, INVALID_SCORE,
                   INVALID_MALFORMED, INVALID_NO_FIXTURE)
#: per-sample processing times kept for the latency percentiles
LATENCY_WINDOW = 4096
#: ``position[0]`` of the stamped winner for ``unknown`` (a CF's is its index in the labels)
UNKNOWN_INDEX = -1.0


class Engine:
    """One loaded model and everything built from it for the hot path (swapped as a whole).

    Outputs are pre-serialized: a std_msgs/String per CF, the labelled DiagnosticArrays and
    the numeric JointStates (:class:`~cf_recognition.io.cdr.NamedValuesCdr`) from templates.
    """

    def __init__(self, model, path: str, settings: dict[str, Any]) -> None:
        self.model = model
        self.path = path
        self.model_id = str(model.model_id)
        self.extractor = model.extractor
        self.classifier = model.classifier
        self.fixture_relative = model.extractor.pose_frame == 'fixture'
        self.fixture: FixturePose | None = None
        try:
            self.pipeline = RecognitionPipeline(
                model, smoothing=settings['smoothing'],
                dwell_time_s=settings['dwell_time_s'] or None,
                reject_unknown=settings['reject_unknown'])
        except (CFRecognitionError, ValueError, TypeError) as err:
            # PipelineError (a ValueError) names what the options or the model's metadata
            # cannot give; a metadata value of the wrong kind meets float() as a TypeError.
            raise ParameterError(f'model {self.model_id} cannot run with smoothing='
                                 f"{settings['smoothing']!r}, dwell_time_s="
                                 f"{settings['dwell_time_s']!r}, reject_unknown="
                                 f"{settings['reject_unknown']!r}: {err}") from err
        self.labels = self.pipeline.labels
        self.smoother = self.pipeline.smoother
        self.label_cdr = {label: string_cdr(label) for label in self.labels + (UNKNOWN,)}
        self.log_likelihood_cdr = LabelledValuesCdr('log_likelihoods', self.labels,
                                                    self.model_id)
        self.posterior_cdr = LabelledValuesCdr('posterior', self.labels, self.model_id)
        self.log_likelihood_values_cdr = NamedValuesCdr(self.labels)
        self.posterior_values_cdr = NamedValuesCdr(self.labels)
        index = {label: float(i) for i, label in enumerate(self.labels)}
        index[UNKNOWN] = UNKNOWN_INDEX
        self.winner_index = index
        self.winner_cdr = {label: NamedValuesCdr((label,)) for label in index}

    @classmethod
    def load(cls, path: str, settings: dict[str, Any]) -> Engine:
        """Load ``path`` and build an engine; ModelFileError/ParameterError on failure."""
        if not path:
            raise ParameterError(MISSING_MODEL)
        if not os.path.lexists(path):
            raise ModelFileError(f'model file {path} does not exist: train one with '
                                 '`cf-recognition train` or fix model_path')
        try:
            model = model_io.load_model(path)
        except CFRecognitionError:
            raise
        except Exception as err:  # noqa: BLE001 - see below
            # A live reload must never kill the node: whatever a hostile or broken file makes
            # the loader raise (TypeError, RecursionError, MemoryError, ...), the running model
            # stays and the failure is reported as any other load error.
            raise ModelFileError(f'{path} cannot be loaded ({type(err).__name__}: '
                                 f'{str(err)[:200]})') from err
        return cls(model, path, settings)

    def rebuilt(self, settings: dict[str, Any]) -> Engine:
        """The same model with new post-processing settings (and the same fixture)."""
        engine = Engine(self.model, self.path, settings)
        engine.use_fixture(self.fixture)
        return engine

    def use_fixture(self, fixture: FixturePose | None) -> None:
        """Take poses relative to ``fixture`` from the next sample on (fixture-relative models;
        a base-frame model ignores it)."""
        if not self.fixture_relative:
            return
        self.fixture = fixture
        if fixture is not None:
            self.pipeline.use_fixture(fixture)

    def posterior(self) -> list[float]:
        """p(CF | x) of the last decided sample, normalised (NaN for all when every CF gave
        -inf: there is no posterior)."""
        log_post = self.pipeline.log_posterior
        best = max(log_post)
        if best == -math.inf:
            return [math.nan] * len(log_post)
        exp = [math.exp(v - best) for v in log_post]
        total = sum(exp)
        return [v / total for v in exp]


#: ``on_decided(engine, stamp_ns, label, wrench (6,), position (3,), quaternion (4,))``
DecidedCallback = Callable[[Engine, int, str, Any, Any, Any], None]
#: ``on_rejected(stream, reason, detail)``: one dropped message (already counted)
RejectedCallback = Callable[[int, str, str], None]


class SamplePath:
    """The hot path of :mod:`this module <cf_recognition.ros.recognition>` and its counters.

    ``engine`` is read once per sample (a reload swaps :attr:`engine` between samples);
    ``on_decided`` publishes a decision, ``on_rejected`` warns about a dropped message.
    """

    def __init__(self, settings: dict[str, Any], engine: Engine, on_decided: DecidedCallback,
                 on_rejected: RejectedCallback) -> None:
        self.engine = engine
        self._on_decided = on_decided
        self._on_rejected = on_rejected
        depth = settings['max_pending'] + 2
        self._wrench_rows = np.zeros((depth, 6))
        self._pose_rows = np.zeros((depth, 7))
        self._position_views = [row[:3] for row in self._pose_rows]
        self._quaternion_views = [row[3:] for row in self._pose_rows]
        self._next_row = [0, 0]
        self._ring = depth
        self.pairer: StampPairer | PoseSampler = make_pairer(settings)
        self._exact = settings['pairing'] == PAIR_EXACT
        self.apply_settings(settings)
        self.processed = 0
        self.invalid = {reason: [0, 0] for reason in INVALID_REASONS}
        self._latency_ns = np.zeros(LATENCY_WINDOW, dtype=np.int64)
        self._latency_count = 0

    # ------------------------------------------------------------------------- settings
    def apply_settings(self, settings: dict[str, Any]) -> None:
        """Copy the live-changeable settings the hot path reads into plain attributes."""
        self._wrench_frame = settings['expected_wrench_frame'].encode()
        self._pose_frame = settings['expected_pose_frame'].encode()
        self._norm_tol = settings['quaternion_norm_tol']
        pairer = self.pairer
        pairer.tolerance_ns = s_to_ns(settings['pair_tolerance_s'])
        pairer.stale_timeout_ns = s_to_ns(settings['stale_timeout_s'])
        if not self._exact:
            pairer.max_pose_age_ns = s_to_ns(settings['max_pose_age_s'])

    def use_pairing(self, settings: dict[str, Any]) -> None:
        """Another pairing mode: start it afresh (what waited for a partner is counted
        unpaired)."""
        self.pairer.reset()
        self.pairer = make_pairer(settings)
        self._exact = settings['pairing'] == PAIR_EXACT
        self.apply_settings(settings)

    def reset(self) -> None:
        """Nothing pairs or smooths across this point (an inactive spell)."""
        self.pairer.reset()
        self.engine.pipeline.reset()

    # ------------------------------------------------------------------------- counters
    def invalid_total(self) -> int:
        return sum(sum(counts) for counts in self.invalid.values())

    def invalid_by_stream(self) -> list[int]:
        """Dropped messages of (wrench, pose)."""
        return [sum(c[s] for c in self.invalid.values()) for s in (WRENCH, POSE)]

    def latency_percentiles_ms(self) -> tuple[float, float]:
        """(p50, p99) of the callback processing time over the last samples, in ms."""
        n = min(self._latency_count, LATENCY_WINDOW)
        if n == 0:
            return math.nan, math.nan
        p50, p99 = np.percentile(self._latency_ns[:n], [50, 99]) * 1e-6
        return float(p50), float(p99)

    # ------------------------------------------------------------------------- hot path
    def on_wrench(self, buf: bytes) -> None:
        """fri/wrench, serialized: no message object is ever built."""
        start_ns = time.perf_counter_ns()
        row = self._next_row[WRENCH]
        self._accept(WRENCH, row, read_wrench_cdr(buf, self._wrench_rows[row]),
                     self._wrench_frame, start_ns)

    def on_pose(self, buf: bytes) -> None:
        """fri/pose, serialized."""
        start_ns = time.perf_counter_ns()
        row = self._next_row[POSE]
        self._accept(POSE, row, read_pose_cdr(buf, self._pose_rows[row], self._norm_tol),
                     self._pose_frame, start_ns)

    def _accept(self, stream: int, row: int, read: tuple[int, bytes, str | None],
                expected_frame: bytes, start_ns: int) -> None:
        """One unpacked sample of ``stream`` in ring row ``row``: check, pair, recognize."""
        stamp_ns, frame, reason = read
        if reason is not None:
            self._reject(stream, reason)
            return
        if expected_frame and frame != expected_frame:
            self._reject(stream, INVALID_FRAME_ID, frame.decode(errors='replace'))
            return
        if not self._exact:
            # nearest/hold: the sampler copies the pose; a pose may complete several wrenches.
            payload = row if stream == WRENCH else self._pose_rows[row].tolist()
            pairs = self.pairer.add(stream, stamp_ns, payload)
            if not pairs and self.pairer.last_rejection is not None:
                self._reject(stream, self.pairer.last_rejection)
                return
            self._next_row[stream] = (row + 1) % self._ring
            for stamp, wrench_row, pose in pairs:
                self._recognize(stream, stamp, wrench_row, pose[:3], pose[3:], start_ns)
            return
        pair = self.pairer.add(stream, stamp_ns, row)
        if pair is None:
            if self.pairer.last_rejection is not None:
                self._reject(stream, self.pairer.last_rejection)
            else:
                self._next_row[stream] = (row + 1) % self._ring
            return
        self._next_row[stream] = (row + 1) % self._ring
        stamp_ns, wrench_row, pose_row = pair
        self._recognize(stream, stamp_ns, wrench_row, self._position_views[pose_row],
                        self._quaternion_views[pose_row], start_ns)

    def _recognize(self, stream: int, stamp_ns: int, wrench_row: int, position, quaternion,
                   start_ns: int) -> None:
        engine = self.engine  # one read: a reload swaps the whole engine between samples
        if engine.fixture_relative and engine.fixture is None:
            self._reject(stream, INVALID_NO_FIXTURE)
            return
        wrench = self._wrench_rows[wrench_row]
        try:
            label = engine.pipeline.step(stamp_ns, wrench, position, quaternion)
        except FeatureError:
            self._reject(stream, INVALID_SCORE)
            return
        self.processed += 1
        self._on_decided(engine, stamp_ns, label, wrench, position, quaternion)
        self._latency_ns[self._latency_count % LATENCY_WINDOW] = (time.perf_counter_ns()
                                                                  - start_ns)
        self._latency_count += 1

    def _reject(self, stream: int, reason: str, detail: str = '') -> None:
        self.invalid[reason][stream] += 1
        self._on_rejected(stream, reason, detail)
