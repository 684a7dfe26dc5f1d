"""The simulator's output pinned: a change of physics, control law or FRI model shows here.

``test/fixtures/sim_reference.npz`` holds what three short runs produced, sample by sample: the
labels, the FRI wrench, pose and validity, the true wrench, the stamps, and the set-points the
plan gave (to tell a changed plan from a changed simulation). Speed-ups of the simulator must
leave it as it is: the labels identical, every float within ``TOLERANCE`` (a reordered sum
moves the last bits, nothing more).

How it was made: ``python test/test_sim_reference.py`` (this file as a script) runs the
``CASES`` below and writes the file. Regenerate it only for an intended change of what the
simulator computes, never to make a speed-up pass, and say so in the commit.
"""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

from cf_sim_bridge.sim import LwrCornerSim
from cf_sim_bridge.tasks import load_task

REFERENCE = Path(__file__).parent / 'fixtures' / 'sim_reference.npz'
#: N, N m, m and quaternion units alike: far below any physical effect, far above rounding
TOLERANCE = 1e-9
#: the set-points are kept for every this many samples (enough to recognise a changed plan)
SETPOINT_EVERY = 10


def _moved_guided_short():
    # the stand moved and turned: the frame mapping of set-points, hand and labeller
    return dataclasses.replace(load_task('short'), motion='guided',
                               fixture_offset_m=(0.01, -0.015, 0.005), fixture_yaw_deg=4.0)


#: name -> (task, seed, LwrCornerSim keyword arguments, samples (None: the whole task))
CASES = {
    # the default: programmed motion, joint-torque FRI, 500 Hz control, 100 Hz samples; every
    # CF of the short task
    'short_torque': (lambda: 'short', 11, {}, None),
    # the operator's hand and the wander, on a moved stand
    'short_guided_moved': (_moved_guided_short, 5, {}, 300),
    # the ideal FRI model with control and samples at 1 kHz (the live node's wrench rate)
    'short_ideal_1khz': (lambda: 'short', 2, {'fri_model': 'ideal', 'control_hz': 1000.0,
                                              'sample_hz': 1000.0}, 400),
}

FLOATS = ('wrench', 'true_wrench', 'position', 'quaternion', 'setpoint_position',
          'setpoint_quaternion')


def record(name: str) -> dict[str, np.ndarray]:
    """Run case ``name`` and return its arrays (see the module docstring)."""
    task, seed, kwargs, limit = CASES[name]
    out: dict[str, list] = {k: [] for k in ('label', 'stamp_ns', 'valid', *FLOATS)}
    with LwrCornerSim(task(), seed, **kwargs) as sim:
        while (limit is None or len(out['label']) < limit) and \
                (sample := sim.step_sample()) is not None:
            out['label'].append(sample.contact_formation)
            out['stamp_ns'].append(sample.stamp_ns)
            out['valid'].append(sample.wrench_valid)
            out['wrench'].append(sample.wrench)
            out['true_wrench'].append(sample.true_wrench)
            out['position'].append(sample.position)
            out['quaternion'].append(sample.quaternion_xyzw)
            pos_d, quat_d, _ = sim.plan.setpoint(sim.time_s)
            out['setpoint_position'].append(pos_d)
            out['setpoint_quaternion'].append(quat_d)
        stats = [sim.stats.arm_contact_samples, sim.stats.dropped_wrench_samples]
    arrays = {k: np.array(v) for k, v in out.items()}
    for key in ('setpoint_position', 'setpoint_quaternion'):
        arrays[key] = arrays[key][::SETPOINT_EVERY]
    arrays['label'] = arrays['label'].astype(str)
    arrays['stats'] = np.array(stats)
    return arrays


@pytest.fixture(scope='module')
def reference() -> dict[str, np.ndarray]:
    with np.load(REFERENCE, allow_pickle=False) as data:
        return dict(data)


@pytest.mark.parametrize('name', sorted(CASES))
def test_the_simulator_computes_what_it_computed(reference, name):
    ref = {key[len(name) + 1:]: value for key, value in reference.items()
           if key.startswith(name + '/')}
    got = record(name)
    assert set(got) == set(ref)
    for key in ('setpoint_position', 'setpoint_quaternion'):
        # a different plan is a change of the task's draws (cf_sim_bridge/tasks.py), not of
        # the simulation: then the reference must be regenerated on purpose
        np.testing.assert_allclose(got[key], ref[key], rtol=0, atol=TOLERANCE,
                                   err_msg=f'{name}: the plan differs from the reference')
    assert got['label'].tolist() == ref['label'].tolist()
    np.testing.assert_array_equal(got['stamp_ns'], ref['stamp_ns'])
    np.testing.assert_array_equal(got['valid'], ref['valid'])
    np.testing.assert_array_equal(got['stats'], ref['stats'])
    for key in ('wrench', 'true_wrench', 'position', 'quaternion'):
        np.testing.assert_allclose(got[key], ref[key], rtol=0, atol=TOLERANCE,
                                   err_msg=f'{name}: {key}')


def test_the_reference_covers_contacts_and_every_path(reference):
    # the pin is only worth something if the runs touch: several CFs, real contact forces
    labels = set(reference['short_torque/label'].tolist())
    assert {'fs', 'v-f', 'f-f', '2f-2f'} <= labels
    assert np.abs(reference['short_torque/true_wrench'][:, :3]).max() > 10.0
    assert len(set(reference['short_guided_moved/label'].tolist())) >= 2
    assert len(reference['short_ideal_1khz/label']) == CASES['short_ideal_1khz'][3]


def main() -> int:
    arrays = {f'{name}/{key}': value for name in CASES for key, value in record(name).items()}
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(REFERENCE, **arrays)
    print(f'wrote {REFERENCE}: {", ".join(f"{k} {v.shape}" for k, v in arrays.items())}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
