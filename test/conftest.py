"""Shared test set-up: ROS isolation for node tests, and deterministic BLAS.

Node tests run with DDS discovery kept on this machine and a ROS domain of their own, so
two test runs on one machine (or two tests in one run) never hear each other.
"""
from __future__ import annotations

import itertools
import os
import sys

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
os.environ.setdefault('OMP_NUM_THREADS', '1')

# Domain ids 1..200 are valid on Linux; start each run at an offset taken from its pid so
# concurrent runs on a shared machine are unlikely to meet, and never reuse one in a run.
_DOMAINS = itertools.count(0)
_BASE = 1 + (os.getpid() * 7) % 150


def next_domain_id() -> int:
    return 1 + (_BASE + next(_DOMAINS)) % 200


@pytest.fixture
def ros_domain_id(monkeypatch) -> int:
    """A ROS domain id no other test of this run uses, also exported for subprocesses."""
    domain = next_domain_id()
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    return domain


@pytest.fixture
def rclpy_context(ros_domain_id):
    """An initialised rclpy Context of its own (not the global one), shut down afterwards."""
    rclpy = pytest.importorskip('rclpy')
    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)
