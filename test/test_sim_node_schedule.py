"""The lwr_sim node on a machine too slow for its rate: stamps stay on the simulated time grid
and /diagnostics says how far behind it runs (the slowness is made, not hoped for)."""
from __future__ import annotations

import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from cf_sim_bridge.sim_node import LwrSimNode  # noqa: E402

#: each simulated sample is made to take this long: at most 200 samples/s of the nominal 500
SLOW_S = 0.005


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_a_node_behind_its_rate_keeps_the_grid_and_says_so(rclpy_context):
    node = LwrSimNode(context=rclpy_context, parameter_overrides=[
        Parameter('task', value='short'), Parameter('wrench_rate_hz', value=500.0),
        Parameter('pose_rate_hz', value=250.0), Parameter('diagnostics_period_s', value=0.3)])
    real_step = node.sim.step_sample

    def slow_step():
        time.sleep(SLOW_S)
        return real_step()

    node.sim.step_sample = slow_step
    # the stamps as published (what the transport then delivers of a burst is DDS's matter)
    wrenches: list[int] = []
    publish = node._wrench_pub.publish

    def publish_and_note(msg):
        wrenches.append(_stamp_ns(msg))
        publish(msg)

    node._wrench_pub.publish = publish_and_note
    probe = Node('schedule_probe', context=rclpy_context)
    received: list[int] = []
    statuses: list = []
    probe.create_subscription(WrenchStamped, 'fri/wrench',
                              lambda m: received.append(_stamp_ns(m)), 1000)
    probe.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: statuses.extend(s for s in m.status if s.name.endswith('lwr_sim: simulator')),
        10)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    executor.add_node(probe)
    try:
        deadline = time.monotonic() + 20.0
        while (len(wrenches) < 150 or len(statuses) < 3) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
    finally:
        executor.shutdown()
        node.destroy_node()
        probe.destroy_node()
    assert len(wrenches) >= 150 and len(statuses) >= 3
    assert received and set(received) <= set(wrenches)
    # every sample of the run 2 ms of simulated time after the one before, however late
    assert set(np.diff(wrenches).tolist()) == {2_000_000}
    last = statuses[-1]
    values = {kv.key: kv.value for kv in last.values}
    assert last.level == DiagnosticStatus.WARN, last.message
    assert float(values['rate_hz']) < 0.6 * float(values['target_rate_hz']) == 0.6 * 500.0
    assert float(values['behind_s']) > 0.1
    assert 'behind its schedule' in last.message
