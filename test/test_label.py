"""`cf-recognition label`: forced alignment of small real bags to a known CF sequence."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_dataset import SEQUENCE, synthetic_samples, write_bag

from cf_recognition import cli
from cf_recognition.io.bagio import POSE_TYPE, BagWriter, pose_cdr
from cf_recognition.io.dataset import load_dataset, load_segmentation

#: 0.6-1.4 s per CF at 100 Hz, fs three times (the alignment must keep repeats apart)
LONG = tuple((cf, 2 * n) for cf, n in SEQUENCE)
NAMES = ' '.join(cf for cf, _ in LONG)


def _cli(capsys, *argv) -> tuple[int, str, str]:
    status = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


@pytest.fixture(scope='module')
def bags(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp('label_bags')
    model = root / 'model.npz'
    train = write_bag(root / 'train', synthetic_samples(LONG, seed=11))
    assert cli.main(['train', str(train), '--out', str(model)]) == 0
    return {'train': train, 'test': write_bag(root / 'test', synthetic_samples(LONG, seed=12)),
            'model': model}


def test_with_a_model_the_labels_match_the_truth_and_train_reads_them(tmp_path, capsys, bags):
    seg = tmp_path / 'seg.csv'
    status, out, err = _cli(capsys, 'label', bags['test'], '--sequence', NAMES, '--model',
                            bags['model'], '--out', seg, '--labels-topic',
                            '/sim/contact_formation', '--json')
    assert status == 0, err
    result = json.loads(out)
    assert result['comparison']['accuracy'] >= 0.99
    assert result['comparison']['median_boundary_error_s'] <= 0.02
    assert [s['cf'] for s in result['segments']] == NAMES.split()
    assert set(result['judges']) == {'model', 'contact'}     # no stand pose: no planes
    assert all(s['fits']['model'] == s['fit'] >= 0.9 for s in result['segments'])
    assert all(0.0 <= c <= 1.0 for c in result['boundary_confidence'])
    assert len(result['boundary_confidence']) == len(LONG) - 1
    assert (tmp_path / 'seg.png').stat().st_size > 10_000
    segments = load_segmentation(seg)
    assert [s.contact_formation for s in segments] == NAMES.split()
    # The file labels every sample (no gap, nothing outside the bag) as the alignment did.
    truth = load_dataset(bags['test'])
    relabelled = load_dataset(bags['test'], segmentation=seg)
    assert len(relabelled) == len(truth) and relabelled.report['unlabelled'] == 0
    assert np.mean(relabelled.labels == truth.labels) == pytest.approx(
        result['comparison']['accuracy'])
    status, out, err = _cli(capsys, 'train', bags['test'], '--labels', seg, '--out',
                            tmp_path / 'auto.npz')
    assert status == 0, err
    text = seg.read_text()
    assert text.startswith('start,end,cf\n# cf-recognition label') and 'confidence' in text


@pytest.mark.parametrize('rounds', [0, 2])
def test_without_a_model_change_points_and_re_estimation(tmp_path, capsys, bags, rounds: int):
    seg = tmp_path / 'seg.csv'
    status, out, err = _cli(capsys, 'label', bags['test'], '--sequence', NAMES, '--out', seg,
                            '--rounds', rounds, '--no-plot', '--labels-topic',
                            '/sim/contact_formation')
    assert status == 0, err
    assert 'change points of the wrench' in out and 'label accuracy' in out
    accuracy = float(out.split('label accuracy ')[1].split('%')[0])
    assert accuracy >= 97.0
    ran = int(out.split(' re-estimation round')[0].split()[-1])
    assert ran == 0 if rounds == 0 else 1 <= ran <= rounds    # stops early once stable
    assert not (tmp_path / 'seg.png').exists()


def test_a_cf_the_model_lacks_is_refused_unless_bootstrapping(tmp_path, capsys, bags):
    seg = tmp_path / 'seg.csv'
    sequence = NAMES.replace('f-f', 'e-f', 1)
    status, _, err = _cli(capsys, 'label', bags['test'], '--sequence', sequence, '--model',
                          bags['model'], '--out', seg)
    assert status == 2 and "['e-f']" in err and 'leave out --model' in err
    assert not seg.exists()
    # Without a model the names are the user's: any CF name will do.
    status, _, err = _cli(capsys, 'label', bags['test'], '--sequence', sequence, '--out', seg,
                          '--no-plot', '--rounds', 1)
    assert status == 0, err
    assert [s.contact_formation for s in load_segmentation(seg)] == sequence.split()


def test_a_sequence_that_does_not_fit_names_the_part(tmp_path, capsys, bags):
    seg = tmp_path / 'seg.csv'
    swapped = NAMES.replace('f-f 2f-2f', '2f-2f f-f')     # the order the recording does not have
    status, _, err = _cli(capsys, 'label', bags['test'], '--sequence', swapped, '--model',
                          bags['model'], '--out', seg)
    assert status == 2, err
    assert 'does not fit' in err and "'2f-2f'" in err and 'of the sequence' in err
    assert not seg.exists() and not seg.with_suffix('.png').exists()
    # --min-fit 0 accepts it (then it is the user's call).
    status, _, err = _cli(capsys, 'label', bags['test'], '--sequence', swapped, '--model',
                          bags['model'], '--out', seg, '--min-fit', 0, '--no-plot')
    assert status == 0, err


def test_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys, bags):
    seg = tmp_path / 'seg.csv'
    no_pose = tmp_path / 'no_pose'
    with BagWriter(no_pose) as bag:
        bag.write('/fri/pose_other', POSE_TYPE, 1, pose_cdr(1, (0, 0, 0), (0, 0, 0, 1)))
    status, _, err = _cli(capsys, 'label', no_pose, '--sequence', 'fs', '--out', seg)
    assert status == 2 and 'no wrench topic' in err and '/fri/pose_other' in err
    long = ' v-f '.join([NAMES] * 4)   # no CF twice in a row
    status, _, err = _cli(capsys, 'label', bags['test'], '--sequence', long, '--model',
                          bags['model'], '--out', seg)
    assert status == 2 and 'needs at least' in err and 'minimum duration' in err
    for argv, message in ((('--sequence', ' , '), '--sequence is empty'),
                          (('--sequence', NAMES, '--rounds', '-1'), '--rounds must be >= 0'),
                          (('--sequence', NAMES, '--min-fit', '2'), '--min-fit must be in'),
                          (('--sequence', NAMES, '--min-duration-s', '0'),
                           '--min-duration-s must be > 0'),
                          (('--sequence', 'fs unknown fs'), "names 'unknown'"),
                          (('--sequence', 'fs other fs'), "names 'other'"),
                          (('--sequence', 'fs v-f v-f fs'), "'v-f' twice in a row")):
        status, _, err = _cli(capsys, 'label', bags['test'], *argv, '--out', seg)
        assert status == 2 and message in err, err
        assert len(err.strip().splitlines()) == 1
    assert not seg.exists()


def test_the_change_points_find_a_light_contact_beside_a_force_overshoot():
    """Without a model the boundaries come from change points of the log-compressed wrench: a
    0.8 s force overshoot on entering a heavy contact (fy -29 N, then -9 N held) does not take
    the boundary of a short free-space visit after a light contact (fz 10 N), as it does on
    the raw wrench."""
    from cf_recognition.cli.label import _contact_scale, _standardised
    from cf_recognition.core.alignment import change_point_segmentation

    def held(n, fy, fz):
        x = np.zeros((n, 6))
        x[:, 1], x[:, 2] = fy, fz
        return x

    w = np.vstack([held(400, 0, 0), held(150, 4, 10), held(300, 0, 0), held(500, -9, 14),
                   held(200, 0, 0)])
    w[850:930, 1] = -29.0
    w += np.random.default_rng(3).normal(0.0, 0.3, w.shape)
    truth = [0, 400, 550, 850, 1350]
    found = change_point_segmentation(_standardised(_contact_scale(w)), 5, 30, 1).starts
    assert np.max(np.abs(found - truth)) <= 3
    raw = change_point_segmentation(_standardised(w), 5, 30, 1).starts
    assert np.max(np.abs(raw - truth)) > 50      # what the compression is for


@pytest.mark.parametrize('wrong', ['fs v-f fs 2f-2f fs', 'fs v-f f-f 2f-2f fs',
                                   'fs v-f fs 2f-2f f-f fs v-f fs'])
def test_without_a_model_a_sequence_that_does_not_fit_is_refused(tmp_path, capsys, bags,
                                                                 wrong: str):
    """The fit is judged by the other segments, never by a model of the proposed labels
    (which fits any sequence it was fitted on); the recording is fs v-f fs f-f 2f-2f fs."""
    seg = tmp_path / 'seg.csv'
    status, _, err = _cli(capsys, 'label', bags['test'], '--sequence', wrong, '--out', seg)
    assert status == 2 and 'does not fit the recording' in err, err
    assert len(err.strip().splitlines()) == 1
    assert not seg.exists() and not seg.with_suffix('.png').exists()


def _quaternion(axis, angle_deg: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    half = np.radians(angle_deg) / 2
    return np.append(np.sin(half) * axis, np.cos(half))


def _corner_samples(visits, seed: int = 5) -> dict:
    """A 70-mm cube held at its centre against the corner of the stand at the origin (floor
    z = 0, walls x = 0 and y = 0, free space at x, y < 0 and z > 0), physically consistent:
    per visit (cf, pose of the touching features, the planes' normal forces in N) the tool
    pose that puts exactly those vertices on those planes, pressing with those forces."""
    from cf_recognition.core.contact_geometry import ObjectGeometry, _rotations

    poses = {'fs': ((1, 0, 0), 0.0, ()), 'v-f': ((1, 1, 0), 12.0, ('floor',)),
             'e-f': ((1, 0, 0), 12.0, ('floor',)), 'f-f': ((1, 0, 0), 0.0, ('floor',)),
             'ef-2f': ((0, 0, 1), 12.0, ('floor', 'wall_x')),
             '2f-2f': ((1, 0, 0), 0.0, ('floor', 'wall_x')),
             '3f-3f': ((1, 0, 0), 0.0, ('floor', 'wall_x', 'wall_y'))}
    rng = np.random.default_rng(seed)
    vertices = ObjectGeometry.cube(0.07).vertices_in_tool()
    wrench, position, quat, labels = [], [], [], []
    for cf, n, forces in visits:
        axis, angle, planes = poses[cf]
        q = _quaternion(axis, angle)
        v = vertices @ _rotations(q[None, :])[0].T
        # each touched plane 0.2 mm into its nearest vertex, the others 50 mm away
        centre = np.array([-0.05 - v[:, 0].max(), -0.05 - v[:, 1].max(), 0.05 - v[:, 2].min()])
        for plane, axis_k, sign in (('floor', 2, 1), ('wall_x', 0, -1), ('wall_y', 1, -1)):
            if plane in planes:
                extreme = v[:, axis_k].min() if sign > 0 else v[:, axis_k].max()
                centre[axis_k] = -extreme - sign * 0.0002
        force_base = np.zeros(3)
        for plane, f in zip(planes, forces):
            force_base += {'floor': (0, 0, f), 'wall_x': (-f, 0, 0), 'wall_y': (0, -f, 0)}[plane]
        force_tool = _rotations(q[None, :])[0].T @ force_base
        wrench.append(np.hstack([force_tool + 0.3 * rng.standard_normal((n, 3)),
                                 0.02 * rng.standard_normal((n, 3))]))
        position.append(centre + 2e-5 * rng.standard_normal((n, 3)))
        wobble = np.stack([_quaternion(axis, angle + a) for a in
                           0.01 * rng.standard_normal(n)])      # the encoders' noise
        quat.append(wobble)
        labels += [cf] * n
    from test_dataset import PERIOD_NS, START_NS
    return {'stamps_ns': START_NS + PERIOD_NS * np.arange(len(labels), dtype=np.int64),
            'wrench': np.vstack(wrench), 'position': np.vstack(position),
            'quaternion': np.vstack(quat), 'labels': np.array(labels)}


CORNER = (('fs', 80, ()), ('f-f', 80, (15.0,)), ('2f-2f', 80, (15.0, 10.0)),
          ('f-f', 80, (15.0,)), ('fs', 80, ()), ('v-f', 80, (10.0,)), ('fs', 80, ()))
CORNER_RIGHT = 'fs f-f 2f-2f f-f fs v-f fs'
#: the stand at the base frame's origin, as the recording has no fixture topic
STAND = ('--fixture-pose', '0,0,0,0,0,0,1')


@pytest.fixture(scope='module')
def corner_bag(tmp_path_factory) -> Path:
    return write_bag(tmp_path_factory.mktemp('corner') / 'run', _corner_samples(CORNER))


def test_each_segment_s_cf_is_judged_by_its_planes_and_the_stated_geometry(tmp_path, capsys,
                                                                           corner_bag):
    """Free space and contact where they are, only contact names changed: the force along the
    stand's planes' normals tells a one-plane CF from a two-plane one with no model and no
    geometry; the stated object's vertices on each plane tell f-f from v-f."""
    seg = tmp_path / 'seg.csv'
    geometry = ('--object-sides', '0.07')
    status, out, err = _cli(capsys, 'label', corner_bag, '--sequence', CORNER_RIGHT, *STAND,
                            *geometry, '--out', seg, '--no-plot', '--json')
    assert status == 0, err
    result = json.loads(out)
    assert set(result['judges']) == {'contact', 'planes', 'geometry'}
    for segment in result['segments']:
        assert min(segment['fits'].values()) >= 0.9, segment
    # 2f-2f named 3f-3f: three planes where two push
    wrong = CORNER_RIGHT.replace('2f-2f', '3f-3f')
    status, _, err = _cli(capsys, 'label', corner_bag, '--sequence', wrong, *STAND, '--out', seg)
    assert status == 2 and "CF 3 of the sequence, '3f-3f'" in err and 'planes' in err, err
    assert '2 planes 100%' in err and len(err.strip().splitlines()) == 1
    # v-f named f-f: one plane either way; the stated cube has 1 vertex there, not 4
    wrong = CORNER_RIGHT.replace('v-f', 'f-f')
    status, _, err = _cli(capsys, 'label', corner_bag, '--sequence', wrong, *STAND, '--out',
                          seg, '--no-plot')
    assert status == 0, err                 # what the force alone cannot tell
    status, _, err = _cli(capsys, 'label', corner_bag, '--sequence', wrong, *STAND, *geometry,
                          '--out', seg)
    assert status == 2 and "CF 6 of the sequence, 'f-f'" in err and 'vertices' in err, err
    assert 'v-f 100%' in err
    assert not seg.with_suffix('.png').exists()


def test_without_the_stand_s_pose_the_planes_are_not_judged(tmp_path, capsys, corner_bag):
    seg = tmp_path / 'seg.csv'
    status, out, err = _cli(capsys, 'label', corner_bag, '--sequence',
                            CORNER_RIGHT.replace('2f-2f', '3f-3f'), '--out', seg, '--no-plot')
    assert status == 0, err
    assert 'judged by contact' in out and 'planes:' not in out
    assert 'not judged: how many planes push the object' in out and '--fixture-pose' in out
    assert 'not judged: which CF of one plane count' in out
    status, _, err = _cli(capsys, 'label', corner_bag, '--sequence', CORNER_RIGHT,
                          '--object-sides', '0.07', '--out', seg)
    assert status == 2 and 'no fixture pose' in err, err
    status, _, err = _cli(capsys, 'label', corner_bag, '--sequence', CORNER_RIGHT, *STAND,
                          '--object-sides', '0.2', '--out', seg)
    assert status == 2 and 'inside plane' in err and len(err.strip().splitlines()) == 1, err
    status, _, err = _cli(capsys, 'label', corner_bag, '--sequence', CORNER_RIGHT,
                          '--tool-to-object', '0,0,0,0,0,0,1', '--out', seg)
    assert status == 2 and '--object-sides' in err, err
