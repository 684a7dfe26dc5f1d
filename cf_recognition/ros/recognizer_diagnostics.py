"""The recognizer's health as one DiagnosticStatus, read without side effects.

:func:`recognizer_status` only reads the node; the rates in it are over the window of a
:class:`RateWindow`, which moves on only when the node publishes a report
(:meth:`RateWindow.mark`), so a status may be asked for any number of times (a test, a
service) without changing what the next report says.
"""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticStatus

from cf_recognition.core.pairing import POSE, WRENCH
from cf_recognition.ros.diagnostics import diagnostic_name, stream_id
from cf_recognition.ros.ros_convert import key_values


class RateWindow:
    """Counts at the start of the current report window and when it started."""

    def __init__(self, now_s: float, counts: tuple[int, ...] = (0, 0, 0)) -> None:
        self._start_s = now_s
        self._counts = tuple(counts)

    def rates(self, now_s: float, counts: tuple[int, ...]) -> list[float]:
        """Per-second rates of ``counts`` since the window started (nothing changes)."""
        elapsed_s = max(now_s - self._start_s, 1e-9)
        return [(c - c0) / elapsed_s for c, c0 in zip(counts, self._counts)]

    def mark(self, now_s: float, counts: tuple[int, ...]) -> None:
        """Start the next window (after a report)."""
        self._start_s = now_s
        self._counts = tuple(counts)


def report_counts(path) -> tuple[int, int, int]:
    """(wrench messages, pose messages, decisions) so far: what :class:`RateWindow` rates.
    ``path`` is the node's SamplePath; arrivals count the dropped messages too."""
    received = path.pairer.received
    invalid = path.invalid_by_stream()
    return (received[WRENCH] + invalid[WRENCH], received[POSE] + invalid[POSE],
            path.processed)


def recognizer_status(node, now_s: float) -> DiagnosticStatus:
    """The status of a configured RecognizerNode ``node`` at monotonic time ``now_s``."""
    path = node.sample_path
    pairer = path.pairer
    engine = path.engine
    stand = node.stand
    settings = node.settings
    wrench_rate, pose_rate, output_rate = node.rate_window.rates(now_s, report_counts(path))
    stale, silent = node.stale_streams()
    p50, p99 = path.latency_percentiles_ms()

    level = DiagnosticStatus.OK
    message = f'recognizing: {node.current_cf or "-"}'
    if not node.active:
        message = f'inactive: not subscribed, model {engine.model_id} loaded'
    elif stale:
        level = DiagnosticStatus.WARN
        message = f'stale input ({", ".join(stale)}): not publishing'
    elif silent:
        level = DiagnosticStatus.WARN
        topics = {'wrench': node.wrench_topic, 'pose': node.pose_topic}
        message = f'waiting for {", ".join(topics[s] for s in silent)}'
    if node.last_reload_error:
        level = DiagnosticStatus.WARN
        message += f'; last model reload failed: {node.last_reload_error}'
    reg = stand.registration
    if engine.fixture_relative and engine.fixture is None:
        level = DiagnosticStatus.WARN
        message = f"waiting for the fixture pose on {node.fixture_topic or '(no fixture_topic)'}"
        if stand.training_stand is None:
            message += ' (the model records no training stand to assume)'
    elif stand.assuming_training_stand:
        level = DiagnosticStatus.WARN
        message += f'; {node.no_pose_reason()}: assuming the training stand recorded in the model'
    elif reg is not None and not stand.locked:
        level = max(level, DiagnosticStatus.WARN if reg.state == 'lost' else level)
        message += f'; fixture registration {reg.state}, using the {stand.source} pose'

    values = [
        ('contact_formation', node.current_cf),
        ('model_id', engine.model_id),
        ('model_path', engine.path),
        ('labels', ' '.join(engine.labels)),
        ('wrench_rate_hz', f'{wrench_rate:.1f}'),
        ('pose_rate_hz', f'{pose_rate:.1f}'),
        ('output_rate_hz', f'{output_rate:.1f}'),
        ('processed', path.processed),
        ('invalid', path.invalid_total()),
    ]
    values += [(f'invalid_{reason}', sum(counts)) for reason, counts in path.invalid.items()]
    values += [
        ('unpaired', sum(pairer.unpaired)),
        ('unpaired_wrench', pairer.unpaired[WRENCH]),
        ('unpaired_pose', pairer.unpaired[POSE]),
        ('stale', ' '.join(stale)),
        ('stale_dropped', sum(pairer.stale_dropped)),
        ('pairing', settings['pairing']),
        ('stale_pose', getattr(pairer, 'stale_pose', 0)),
        ('pose_gap', getattr(pairer, 'pose_gap', 0)),
        ('stream_restarts', sum(pairer.restarts)),
        ('latency_p50_ms', f'{p50:.4f}'),
        ('latency_p99_ms', f'{p99:.4f}'),
        ('smoothing', settings['smoothing']),
        ('dwell_time_s', 'n/a' if engine.smoother is None
         else f'{engine.smoother.dwell_time_s:g}'),
        ('reject_unknown', settings['reject_unknown']),
        ('switch_hold_samples', engine.pipeline.switch_hold),
        ('reloads', node.reloads),
        ('reload_failures', node.reload_failures),
        ('last_reload_error', node.last_reload_error),
        ('pose_frame', engine.extractor.pose_frame),
    ]
    if engine.fixture_relative:
        fixture = engine.fixture
        values += [('fixture_source', stand.source),
                   ('fixture_pose', '' if fixture is None else
                    ' '.join(f'{v:.6g}' for v in fixture.values)),
                   ('fixture_rejected', node.fixture_rejected),
                   ('fixture_assumed', stand.assumed)]
    if reg is not None:
        offset, turn = reg.offset
        values += [('fixture_registration', reg.state),
                   ('fixture_registration_updates', reg.updates),
                   ('fixture_offset_m', ' '.join(f'{v:.5f}' for v in offset)),
                   ('fixture_yaw_offset_deg', f'{turn:.3f}')]
    values.append(('lifecycle', 'active' if node.active else 'inactive'))
    return DiagnosticStatus(level=level, name=diagnostic_name(node, 'contact formation'),
                            message=message,
                            hardware_id=stream_id(node.wrench_topic, node.pose_topic),
                            values=key_values(values))
