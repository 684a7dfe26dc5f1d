"""Shared test set-up: ROS isolation for node tests, deterministic BLAS, the slow tiers'
markers, and the fixtures several modules use.

Node tests run with DDS discovery kept on this machine and a ROS domain of their own, so
two test runs on one machine (or two tests in one run) never hear each other.

Tiers (markers registered in setup.cfg): ``ros`` for every test that uses a ROS domain (the
``ros_domain_id`` fixture, directly or through ``rclpy_context``), ``sim`` for the modules that
run the simulator (test_sim_*.py and ``SIM_MODULES``). ``make test`` runs them all;
``pytest -m "not ros and not sim"`` the fast tier.
"""
from __future__ import annotations

import itertools
import os
import sys

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
os.environ.setdefault('OMP_NUM_THREADS', '1')

# Domain ids 1..101 are safe on Linux with Fast DDS's default ports (higher ones may fall into
# the ephemeral port range). A run starts at an offset taken from its pid, so concurrent runs
# on a shared machine are unlikely to meet; CF_TEST_DOMAIN_RANGE=LO-HI confines a run to its
# own block, for several test runs side by side that must never meet.
_DOMAINS = itertools.count(0)
_RANGE = os.environ.get('CF_TEST_DOMAIN_RANGE', '')
if _RANGE:
    _LO, _HI = (int(v) for v in _RANGE.split('-'))
    _BASE = 0
else:
    _LO, _HI = 1, 101
    _BASE = (os.getpid() * 7) % (_HI - _LO + 1)


def next_domain_id() -> int:
    return _LO + (_BASE + next(_DOMAINS)) % (_HI - _LO + 1)


#: the modules besides test_sim_*.py whose tests run the PyBullet simulator
SIM_MODULES = ('test_demo', 'test_ros_native', 'test_colcon_install')


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        if 'ros_domain_id' in getattr(item, 'fixturenames', ()):
            item.add_marker(pytest.mark.ros)
        name = '' if item.module is None else item.module.__name__
        if name.startswith('test_sim_') or name in SIM_MODULES:
            item.add_marker(pytest.mark.sim)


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


@pytest.fixture
def harness(rclpy_context):
    """Start recognizer nodes in this process (``test_recognizer_node.start``): call it with a
    model path and parameters; every node started is closed after the test."""
    from test_recognizer_node import start
    made = []

    def make(model_path, **params):
        peer = start(rclpy_context, model_path, **params)
        made.append(peer)
        return peer
    yield make
    for peer in made:
        peer.close()


@pytest.fixture(scope='session')
def bag(tmp_path_factory):
    """One small training bag of three CFs (free space between two contacts) for the tests of
    ``train``'s options: fs v-f fs f-f fs, a synthetic recording (``test_dataset``)."""
    from test_dataset import synthetic_samples, write_bag
    segments = (('fs', 120), ('v-f', 150), ('fs', 120), ('f-f', 150), ('fs', 120))
    return write_bag(tmp_path_factory.mktemp('training_bags') / 'train',
                     synthetic_samples(segments, seed=47))
