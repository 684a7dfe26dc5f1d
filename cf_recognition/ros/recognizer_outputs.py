"""The recognizer's per-sample outputs: their publishers and one decision published on all.

Topics and types are listed in :mod:`cf_recognition.ros.recognizer_node` and docs/ros.md;
every message is written pre-serialized from the engine's templates
(:class:`~cf_recognition.ros.recognition.Engine`), stamped with the input sample's stamp.
"""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.event_handler import PublisherEventCallbacks
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from cf_recognition.names import (
    CF_OUTPUT,
    CF_STAMPED_OUTPUT,
    LOG_LIKELIHOOD_VALUES_OUTPUT,
    LOG_LIKELIHOODS_OUTPUT,
    POSTERIOR_OUTPUT,
    POSTERIOR_VALUES_OUTPUT,
)
from cf_recognition.ros.recognition import Engine

DEPTH = 10


class DecisionOutputs:
    """The publishers of ``node``'s decisions (``~/...``), created here, destroyed by
    :meth:`destroy`. ``publish_values`` switches the four per-CF value topics."""

    def __init__(self, node, publish_values: bool = True) -> None:
        # Per-sample entities without rclpy's default QoS-event handlers: each handler is one
        # more waitable the executor rebuilds into its wait set for every message (measured:
        # most of the node's per-message CPU). Incompatible QoS is still reported by the peer
        # (its own default handler).
        quiet = PublisherEventCallbacks(use_default_callbacks=False)

        def publisher(msg_type, name: str):
            return node.create_publisher(msg_type, f'~/{name}', DEPTH, event_callbacks=quiet)

        self._node = node
        self.publish_values = publish_values
        self._cf = publisher(String, CF_OUTPUT)
        self._cf_stamped = publisher(JointState, CF_STAMPED_OUTPUT)
        self._log_likelihoods = publisher(DiagnosticArray, LOG_LIKELIHOODS_OUTPUT)
        self._posterior = publisher(DiagnosticArray, POSTERIOR_OUTPUT)
        self._log_likelihood_values = publisher(JointState, LOG_LIKELIHOOD_VALUES_OUTPUT)
        self._posterior_values = publisher(JointState, POSTERIOR_VALUES_OUTPUT)

    def publish(self, engine: Engine, stamp_ns: int, label: str) -> None:
        """The decision ``label`` of the sample stamped ``stamp_ns`` and the values behind it
        (the engine's pipeline holds those of its last step)."""
        self._cf.publish(engine.label_cdr[label])
        self._cf_stamped.publish(engine.winner_cdr[label].serialize(
            stamp_ns, (engine.winner_index[label],)))
        if not self.publish_values:
            return
        log_likelihood = engine.pipeline.log_likelihood.tolist()
        posterior = engine.posterior()
        self._log_likelihood_values.publish(engine.log_likelihood_values_cdr.serialize(
            stamp_ns, log_likelihood))
        self._posterior_values.publish(engine.posterior_values_cdr.serialize(stamp_ns,
                                                                             posterior))
        self._log_likelihoods.publish(engine.log_likelihood_cdr.serialize(stamp_ns,
                                                                          log_likelihood))
        self._posterior.publish(engine.posterior_cdr.serialize(stamp_ns, posterior))

    def destroy(self) -> None:
        for pub in (self._cf, self._cf_stamped, self._log_likelihoods, self._posterior,
                    self._log_likelihood_values, self._posterior_values):
            self._node.destroy_publisher(pub)
