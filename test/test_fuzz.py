"""Careless and hostile input, generated from seeds (test/fuzzing.py), judged in a subprocess
under a memory cap (RLIMIT_AS) with a per-case alarm.

Every case must end as one clear error line with a non-zero exit, or be accepted (a mutation
that left the input valid), with no traceback, no hang, no memory exhaustion, no file outside
the case's ``out/`` changed, and - for model files - a running recognizer that kept its model
through ``model_path`` and ``~/reload_model``. The named cases are one per finding of the
campaign that motivated this suite, each with the verdict it must get. The long campaign
(>= 1000 cases per class) is bench/fuzz_campaign.py.
"""
from __future__ import annotations

import collections
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fuzzing  # noqa: E402

#: generated cases per class in CI (the campaign runs >= 1000)
CASES_PER_CLASS = 12
SEED = 17


@pytest.fixture(scope='module')
def results(tmp_path_factory, ros_domain_id_module):
    root = tmp_path_factory.mktemp('fuzz')
    fixtures = fuzzing.make_fixtures(root)
    try:
        cases = fuzzing.named_cases(root, fixtures)
        for cls in fuzzing.CLASSES:
            cases += fuzzing.make_cases(cls, SEED, CASES_PER_CLASS, root, fixtures)
        return fuzzing.run_batch(root, cases)
    finally:
        fuzzing.release_mounts()   # the read-only and full file systems of the named cases


@pytest.fixture(scope='module')
def ros_domain_id_module():
    """A ROS domain of this module's own for the runner's nodes (conftest's is per test)."""
    import os

    from conftest import next_domain_id
    domain = next_domain_id()
    saved = os.environ.get('ROS_DOMAIN_ID')
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    yield domain
    if saved is None:
        os.environ.pop('ROS_DOMAIN_ID', None)
    else:
        os.environ['ROS_DOMAIN_ID'] = saved


def _failures(results, cls=None):
    return [f'{r["id"]} ({r["note"]}): {r["verdict"]} {r["node_error"]} {r["changed"]}\n'
            f'{r["stderr"][-600:]}'
            for r in results if (cls is None or r['cls'] == cls)
            and r['verdict'] in fuzzing.FAILURES]


def test_every_named_finding_gets_its_verdict(results):
    named = [r for r in results if r['cls'] == 'named']
    assert len(named) >= 50
    assert not _failures(results, 'named'), '\n'.join(_failures(results, 'named'))


@pytest.mark.parametrize('cls', fuzzing.CLASSES)
def test_generated_cases_fail_cleanly_or_pass(results, cls):
    mine = [r for r in results if r['cls'] == cls]
    assert len(mine) == CASES_PER_CLASS
    assert not _failures(results, cls), '\n'.join(_failures(results, cls))
    verdicts = collections.Counter(r['verdict'] for r in mine)
    # the generators aim at refusals: most cases must be refused (a generator that stopped
    # producing bad input would pass everything)
    assert verdicts['error'] >= CASES_PER_CLASS // 2, verdicts


def test_the_judge_tells_failures_apart():
    judge = fuzzing.judge
    assert judge(2, 'cf-recognition train: error: bad\n', False, False, []) == 'error'
    assert judge(2, 'usage: x\n   [--a]\ncf-recognition train: error: argument --seed\n',
                 False, False, []) == 'error'
    assert judge(1, 'Traceback (most recent call last):\n  File\nValueError: x\n', False,
                 False, []) == 'traceback'
    assert judge(2, 'error one\nerror two\n', False, False, []) == 'multiline'
    assert judge(None, '', True, False, []) == 'hang'
    assert judge(None, '', False, True, []) == 'memory'
    assert judge(0, '', False, False, ['/x/bag/metadata.yaml']) == 'data_loss'
    assert judge(2, 'x: error: y\n', False, False, [], 'TypeError') == 'node_died'
    assert judge(0, 'warning: twice\n', False, False, []) == 'accepted'
