"""Careless and hostile inputs generated from seeds, and a runner that judges each one.

Used by test/test_fuzz.py (a few cases per class, CI) and bench/fuzz_campaign.py (>= 1000 per
class). Not a test module itself.

Classes (``CLASSES``): ``model`` (model files: corrupt bytes, wrong-typed or deeply nested
metadata with a valid hash, lying .npy headers, zip bombs, pickles, devices, pipes; each one is
also loaded live into a running recognizer), ``bag`` (mutated metadata.yaml and storage
files), ``segmentation`` (CSV/YAML rows), ``task`` (task YAML), ``cli`` (command lines),
``node`` (recognizer ``--ros-args``) and ``output`` (an output option of a command aimed at
an input, a file of another kind, a link into a bag, a name too long).

A case is a command run in-process in the runner subprocess (``python test/fuzzing.py run
WORKDIR CASES.json``) under ``RLIMIT_AS`` (the memory cap) with a per-case alarm (a hang).
Its verdict (:func:`judge`):

* ``error``: non-zero exit and exactly one error line, no traceback;
* ``accepted``: exit 0 (a mutation that left the input valid), no traceback;
* ``traceback``, ``hang``, ``memory`` (MemoryError / the cap hit), ``multiline`` (a failure
  that is not one line), ``data_loss`` (a file outside ``out/`` changed), ``node_died`` (a
  live reload raised out of the node or changed its model): the failures.
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import resource
import shutil
import signal
import sys
import time
import traceback
import zipfile
from pathlib import Path

import numpy as np

CLASSES = ('model', 'bag', 'segmentation', 'task', 'cli', 'node', 'output')
FAILURES = ('traceback', 'hang', 'memory', 'multiline', 'data_loss', 'node_died', 'crash',
            'wrong_message', 'expected_error', 'expected_accepted')
#: address-space cap of the runner above its size after imports (a bomb would need GBs)
MEMORY_CAP_BYTES = 1536 * 1024 * 1024
#: a case still running after this long is a hang (a slow plot under load takes ~20 s)
CASE_TIMEOUT_S = 60.0
NODE_RUN_S = 2.0

LABELS = ('fs', 'v-f', 'f-f')


# ------------------------------------------------------------------------------- fixtures

def make_fixtures(root: Path) -> dict:
    """A small real bag (3 CFs, 200 samples each, label topic) and a model trained on it, in
    ``root/inputs``; returns their paths."""
    from cf_recognition.cli import main as cli_main
    from cf_recognition.io.bagio import BagWriter

    inputs = root / 'inputs'
    inputs.mkdir(parents=True, exist_ok=True)
    bag = inputs / 'run'
    if not bag.exists():
        rng = np.random.default_rng(20261215)
        with BagWriter(bag) as writer:
            k = 0
            for c, label in enumerate(LABELS):
                for _ in range(200):
                    wrench = rng.normal([2.0 * c, -c, 5.0 + 3 * c, 0.1 * c, 0.0, 0.2], 0.5)
                    position = rng.normal([0.5 + 0.01 * c, 0.0, 0.3 - 0.01 * c], 0.002)
                    quat = np.array([0.0, 0.0, 0.0, 1.0]) + rng.normal(0, 0.01, 4)
                    quat /= np.linalg.norm(quat)
                    writer.write_fri_sample(1_000_000_000 + k * 10_000_000, wrench, position,
                                            quat, label)
                    k += 1
    model = inputs / 'model.npz'
    if not model.exists():
        devnull = io.StringIO()
        saved = sys.stdout
        sys.stdout = devnull
        try:
            assert cli_main(['train', str(bag), '--out', str(model), '--components', '2']) == 0
        finally:
            sys.stdout = saved
    return {'bag': str(bag), 'model': str(model)}


# ------------------------------------------------------------------------------- generators

def _rng(cls: str, seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng([seed, CLASSES.index(cls), index])


def _nasty_value(rng: np.random.Generator, depth: int = 0):
    """A random JSON/YAML value of a random type, sometimes absurd."""
    choice = int(rng.integers(0, 12))
    if choice == 0:
        return None
    if choice == 1:
        return bool(rng.integers(0, 2))
    if choice == 2:
        return int(rng.choice([-1, 0, 1, 3, 10**8, -10**12, 2**63]))
    if choice == 3:
        return float(rng.choice([0.0, -1.5, 1e6, 1e300, -1e-300, 0.02]))
    if choice == 4:
        return str(rng.choice(['', 'abc', 'unknown', 'other', 'fs', '\ufeff', 'x' * 5000]))
    if choice == 5 and depth < 3:
        return [_nasty_value(rng, depth + 1) for _ in range(int(rng.integers(0, 4)))]
    if choice == 6 and depth < 3:
        return {str(rng.choice(['a', 'floor', 'fs', 'x'])): _nasty_value(rng, depth + 1)
                for _ in range(int(rng.integers(0, 3)))}
    if choice == 7:
        return 'NaN'   # rendered as a non-finite number by the writers below
    if choice == 8:
        return 'Inf'
    if choice == 9:
        return [0.0] * int(rng.choice([2, 3, 4]))
    return float(rng.normal(0, 10))


def _yaml_value(value) -> str:
    if value == 'NaN':
        return '.nan'
    if value == 'Inf':
        return '.inf'
    return json.dumps(value)


def _deep(n: int, opener: str = '[', closer: str = ']') -> str:
    return opener * n + closer * n


def _billion_laughs() -> str:
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    prev = 'a'
    for name in 'bcdefghi':
        lines.append(f'{name}: &{name} [' + ','.join([f'*{prev}'] * 9) + ']')
        prev = name
    return '\n'.join(lines) + '\n'


def _flip_bytes(data: bytes, rng: np.random.Generator) -> bytes:
    if not data:
        return data
    buf = bytearray(data)
    mode = int(rng.integers(0, 3))
    if mode == 0:   # truncate
        return bytes(buf[:int(rng.integers(0, len(buf)))])
    for _ in range(int(rng.integers(1, 20))):
        buf[int(rng.integers(0, len(buf)))] = int(rng.integers(0, 256))
    if mode == 2:   # and append junk
        buf += bytes(rng.integers(0, 256, int(rng.integers(1, 200)), dtype=np.uint8))
    return bytes(buf)


def _npy(array: np.ndarray) -> bytes:
    fh = io.BytesIO()
    np.lib.format.write_array(fh, array, allow_pickle=False)
    return fh.getvalue()


def _npy_lying(shape: tuple, payload: int) -> bytes:
    fh = io.BytesIO()
    np.lib.format.write_array_header_1_0(fh, {'descr': '<f8', 'fortran_order': False,
                                              'shape': shape})
    return fh.getvalue() + b'\0' * payload


def _write_members(path: Path, members: dict[str, bytes], compress: bool = True) -> None:
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(path, 'w', method) as zf:
        for name, data in members.items():
            zf.writestr(name + '.npy', data)


def _model_case(rng, fixtures: dict, case_dir: Path) -> dict:
    from cf_recognition.core.model_io import content_sha256

    src = Path(fixtures['model'])
    target = case_dir / 'model.npz'
    with np.load(src, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    meta = json.loads(str(arrays['metadata_json'][()]))
    kind = int(rng.integers(0, 10))
    note = ''
    if kind == 0:
        target.write_bytes(_flip_bytes(src.read_bytes(), rng))
        note = 'corrupt bytes'
    elif kind in (1, 2, 3):
        key = str(rng.choice(['labels', 'feature_names', 'training', 'metadata', 'fit_report',
                              'structure', 'covariance_type', 'n_components',
                              'rejection_calibration', 'format_version']))
        if kind == 3:
            meta_text = json.dumps({**meta, key: None})[:-1] + ', "deep": ' + \
                _deep(int(rng.choice([50, 1000, 100_000]))) + '}'
            note = f'deep metadata beside {key}'
        else:
            value = _nasty_value(rng)
            value = float('nan') if value == 'NaN' else value
            meta[key] = value
            meta_text = json.dumps(meta)
            note = f'metadata {key} = {str(value)[:40]!r}'
        arrays['metadata_json'] = np.array(meta_text, dtype=np.str_)
        arrays['content_sha256'] = np.array(content_sha256(arrays), dtype=np.str_)
        _write_members(target, {k: _npy(v) for k, v in arrays.items()})
    elif kind == 4:
        members = {k: _npy(v) for k, v in arrays.items()}
        key = str(rng.choice(sorted(k for k in arrays if k.startswith('gmm_'))))
        shape = tuple(int(v) for v in rng.choice([10**6, 10**5, 3, 12], size=3))
        members[key] = _npy_lying(shape, 300)
        _write_members(target, members)
        note = f'lying header {key} {shape}'
    elif kind == 5:
        members = {k: _npy(v) for k, v in arrays.items()}
        key = str(rng.choice(sorted(k for k in arrays if k.startswith('gmm_'))))
        members[key] = _npy(np.zeros((int(rng.choice([5000, 40000])), 12, 12)))
        _write_members(target, members)
        note = f'zip bomb in {key}'
    elif kind == 6:
        members = {k: _npy(v) for k, v in arrays.items()}
        fh = io.BytesIO()
        np.save(fh, np.array([{'x': 1}], dtype=object), allow_pickle=True)
        members[str(rng.choice(sorted(arrays)))] = fh.getvalue()
        _write_members(target, members)
        note = 'pickled object array'
    elif kind == 7:
        special = str(rng.choice(['/dev/zero', '/dev/null', 'fifo', 'dir', 'missing']))
        if special == 'fifo':
            os.mkfifo(target)
        elif special == 'dir':
            target.mkdir()
        elif special != 'missing':
            target.symlink_to(special)
        note = special
    elif kind == 8:
        members = {k: _npy(v) for k, v in arrays.items()}
        drop = str(rng.choice(sorted(members)))
        del members[drop]
        _write_members(target, members, compress=bool(rng.integers(0, 2)))
        note = f'without {drop}'
    else:
        key = str(rng.choice(sorted(k for k in arrays if arrays[k].dtype.kind == 'f')))
        a = arrays[key].copy()
        a.flat[int(rng.integers(0, a.size))] = float(rng.choice([np.nan, np.inf, -1.0, 0.0,
                                                                 1e308]))
        arrays[key] = a
        arrays['content_sha256'] = np.array(content_sha256(arrays), dtype=np.str_)
        _write_members(target, {k: _npy(v) for k, v in arrays.items()})
        note = f'bad value in {key}'
    return {'argv': ['evaluate', str(target), fixtures['bag']], 'reload': str(target),
            'note': note}


def _bag_case(rng, fixtures: dict, case_dir: Path) -> dict:
    bag = case_dir / 'bag'
    shutil.copytree(fixtures['bag'], bag)
    meta = bag / 'metadata.yaml'
    storage = next(p for p in bag.iterdir() if p.name != 'metadata.yaml')
    kind = int(rng.integers(0, 8))
    text = meta.read_text()
    if kind == 0:
        meta.write_text(_deep(int(rng.choice([100, 10_000, 100_000])), '[', ']'))
        note = 'deep metadata.yaml'
    elif kind == 1:
        meta.write_text(_billion_laughs())
        note = 'billion laughs metadata.yaml'
    elif kind == 2:
        meta.write_text(text.replace("compression_format: ''", "compression_format: zstd")
                        .replace("compression_mode: ''", "compression_mode: "
                                 + str(rng.choice(['FILE', 'MESSAGE']))))
        note = 'claims zstd'
    elif kind == 3:
        lines = text.splitlines()
        i = int(rng.integers(0, len(lines)))
        key = lines[i].split(':')[0]
        lines[i] = f'{key}: {_yaml_value(_nasty_value(rng))}'
        meta.write_text('\n'.join(lines) + '\n')
        note = f'metadata line {i} replaced'
    elif kind == 4:
        meta.write_bytes(_flip_bytes(text.encode(), rng))
        note = 'metadata bytes flipped'
    elif kind == 5:
        storage.write_bytes(_flip_bytes(storage.read_bytes(), rng))
        note = 'storage bytes flipped'
    elif kind == 6:
        meta.unlink()
        note = 'no metadata.yaml'
    else:
        storage.unlink()
        note = 'no storage file'
    if rng.integers(0, 2):
        argv = ['evaluate', fixtures['model'], str(bag)]
    else:
        argv = ['train', str(bag), '--out', str(case_dir / 'out' / 'm.npz'), '--components', '2']
    return {'argv': argv, 'note': note}


def _segmentation_case(rng, fixtures: dict, case_dir: Path) -> dict:
    kind = int(rng.integers(0, 6))
    if kind <= 2:
        path = case_dir / 'seg.csv'
        rows = ['start,end,cf']
        t = 0.0
        for _ in range(int(rng.integers(0, 6))):
            length = float(rng.choice([0.5, 1.0, 2.0, -1.0, 0.0, 1e9]))
            cf = str(rng.choice([*LABELS, 'unknown', 'other', '', 'x' * 200, 'fs,fs']))
            start = str(rng.choice([f'{t:g}', 'nan', 'inf', 'abc', '-1', f'{t:g}']))
            rows.append(f'{start},{t + length:g},{cf}')
            t += abs(length)
        if kind == 1:
            rows.append('0,1,' + 'y' * 200_000)
        text = '\n'.join(rows) + '\n'
        data = text.encode()
        if kind == 2 or rng.integers(0, 3) == 0:
            data = b'\xef\xbb\xbf' + data
        if rng.integers(0, 4) == 0:
            data = _flip_bytes(data, rng)
        path.write_bytes(data)
        note = f'csv {len(rows) - 1} rows'
    else:
        path = case_dir / 'seg.yaml'
        if kind == 3:
            path.write_text(_deep(int(rng.choice([40, 5000, 100_000]))))
            note = 'deep yaml'
        elif kind == 4:
            path.write_text(_billion_laughs())
            note = 'billion laughs'
        else:
            items = []
            for _ in range(int(rng.integers(0, 5))):
                item = {'start': _nasty_value(rng), 'end': _nasty_value(rng),
                        'cf': str(rng.choice([*LABELS, 'unknown']))}
                if rng.integers(0, 4) == 0:
                    item[str(rng.choice(['stop', 'label', 'extra']))] = 1
                items.append('- {' + ', '.join(f'{k}: {_yaml_value(v)}'
                                               for k, v in item.items()) + '}')
            path.write_text('\n'.join(items) + '\n')
            note = f'yaml {len(items)} rows'
    argv = ['train', fixtures['bag'], '--labels', str(path), '--out',
            str(case_dir / 'out' / 'm.npz'), '--components', '2']
    return {'argv': argv, 'note': note}


_WAYPOINT_KEYS = ('cf', 'gap_m', 'press_n', 'tilt_deg', 'move_s', 'hold_s')


def _task_case(rng, fixtures: dict, case_dir: Path) -> dict:
    path = case_dir / 'task.yaml'
    kind = int(rng.integers(0, 6))
    base = ['name: fuzz', 'waypoints:',
            '  - {cf: fs, gap_m: {floor: 0.02, wall_x: 0.04, wall_y: 0.05}, '
            'tilt_deg: [0, 0, 0], hold_s: 0.2}',
            '  - {cf: f-f, press_n: {floor: 10}, move_s: 0.2, hold_s: 0.2}']
    if kind == 0:
        path.write_text(_deep(int(rng.choice([40, 100_000]))))
        note = 'deep yaml'
    elif kind == 1:
        path.write_bytes(bytes(rng.integers(0, 256, int(rng.integers(1, 3000)),
                                            dtype=np.uint8)))
        note = 'binary'
    elif kind == 2:
        key = str(rng.choice(['variations', 'waypoint', 'nmae', 'variation', 'extra']))
        value = '{wander_terms: 100000000}' if key == 'variation' else '{}'
        path.write_text('\n'.join(base[:1] + [f'{key}: {value}'] + base[1:]) + '\n')
        note = f'top-level {key}'
    else:
        lines = list(base)
        for _ in range(int(rng.integers(1, 3))):
            key = str(rng.choice(_WAYPOINT_KEYS + ('speed', 'hold')))
            value = _nasty_value(rng)
            if key in ('hold_s', 'move_s') and rng.integers(0, 2):
                value = float(rng.choice([1e6, 4000.0, -1.0]))
            line = int(rng.integers(2, 4))
            lines[line] = lines[line][:-1] + f', {key}: {_yaml_value(value)}}}'
        text = '\n'.join(lines) + '\n'
        if kind == 5:
            text = text.replace('hold_s: 0.2', 'hold_s: ' + str(rng.choice(['.nan', '.inf',
                                                                            'abc', '[1]'])))
        path.write_text(text)
        note = 'waypoint values'
    argv = ['simulate', '--task', str(path), '--out', str(case_dir / 'out' / 'sim'),
            '--no-progress', '--max-duration-s', '1']
    return {'argv': argv, 'note': note}


def _cli_case(rng, fixtures: dict, case_dir: Path) -> dict:
    bag, model = fixtures['bag'], fixtures['model']
    out = case_dir / 'out'
    afile = case_dir / 'afile.txt'
    afile.write_text('keep me\n')
    values = ['-1', 'inf', 'nan', '-0', '1e308', 'abc', '', '0', '3', str(afile),
              str(case_dir / 'missing' / 'x'), '/proc/none', bag, model]
    pick = lambda: str(rng.choice(values))  # noqa: E731
    command = str(rng.choice(['train', 'evaluate', 'compare', 'plot-run', 'simulate']))
    if command == 'train':
        argv = ['train', bag, '--out', str(rng.choice([str(out / 'm.npz'), bag,
                                                       bag + '/metadata.yaml', str(afile)]))]
        for option in rng.choice(['--seed', '--reg-covar', '--components', '--pair-tolerance-s',
                                  '--rejection-quantile', '--calibration', '--labels'],
                                 size=int(rng.integers(1, 3)), replace=False):
            argv += [str(option), pick()]
    elif command == 'evaluate':
        argv = ['evaluate', str(rng.choice([model, bag, str(afile)])), bag]
        for option in rng.choice(['--plots', '--dwell-time-s', '--fig5-cf', '--labels',
                                  '--smoothing'], size=int(rng.integers(1, 3)), replace=False):
            argv += [str(option), pick()]
    elif command == 'compare':
        argv = ['compare', '--train', bag, '--test', str(rng.choice([bag, pick()])),
                '--reg-covar', pick()]
    elif command == 'plot-run':
        argv = ['plot-run', str(rng.choice([bag, str(afile)])), '--out',
                str(rng.choice([str(afile), str(case_dir), str(case_dir / 'missing' / 'x.png'),
                                str(out / 'x.txt'), bag + '/x.png']))]
    else:
        argv = ['simulate', '--task', 'short', '--seed', pick(), '--out',
                str(rng.choice([str(afile), bag, str(case_dir)])), '--overwrite',
                '--max-duration-s', str(rng.choice(['0.5', 'nan', '-1', 'inf']))]
    return {'argv': argv, 'note': command}


def _node_case(rng, fixtures: dict, case_dir: Path) -> dict:
    names = ['model_path', 'smoothing', 'smothing', 'foo', 'pair_tolerance_s', 'qos_depth',
             'reject_unknown', 'dwell_time_s', 'max_pending', 'stale_timeout_s']
    args = ['recognizer', '--ros-args']
    fifo = case_dir / 'fifo.npz'
    os.mkfifo(fifo)
    for _ in range(int(rng.integers(1, 4))):
        name = str(rng.choice(names))
        value = str(rng.choice(['hmm', '1', '-1', 'nan', '[1,', 'true', "''", '1e9',
                                fixtures['model'], str(fifo), '/dev/zero']))
        args += ['-p', f'{name}:={value}']
    if rng.integers(0, 4) == 0:
        args += ['--params-file', str(rng.choice([str(case_dir / 'none.yaml'), fixtures['bag'],
                                                  fixtures['model']]))]
    if rng.integers(0, 5) == 0:
        args += ['-p', str(rng.choice(['foo', 'a:=[1,', ':=1']))]
    return {'node': args, 'note': ' '.join(args[2:])[:80]}


def _model_with_metadata(fixtures: dict, target: Path, **changes) -> Path:
    """The fixture model with metadata keys replaced (or a raw metadata text under 'text'),
    re-hashed so that only the metadata is wrong."""
    from cf_recognition.core.model_io import content_sha256
    with np.load(fixtures['model'], allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    meta = json.loads(str(arrays['metadata_json'][()]))
    text = changes.pop('text', None)
    meta.update(changes)
    arrays['metadata_json'] = np.array(text if text is not None else json.dumps(meta),
                                       dtype=np.str_)
    arrays['content_sha256'] = np.array(content_sha256(arrays), dtype=np.str_)
    _write_members(target, {k: _npy(v) for k, v in arrays.items()})
    return target


def named_cases(root: Path, fixtures: dict) -> list[dict]:
    """One case per finding of the hostile-input campaign, each with the verdict it must get
    (``expect``) and, where it matters, text the output must hold (``stderr_has``)."""
    bag, model = fixtures['bag'], fixtures['model']
    base = root / 'cases' / 'named'
    if base.exists():
        shutil.rmtree(base)
    base.mkdir(parents=True)
    out = base / 'out'
    cases: list[dict] = []

    def add(name, expect, argv=None, node=None, reload=None, stderr_has=''):
        # expect None: any verdict that is no failure (a mutation a reader may survive)
        case = {'id': f'named_{name}', 'cls': 'named', 'dir': str(base), 'note': name,
                'expect': expect, 'stderr_has': stderr_has}
        if argv is not None:
            case['argv'] = [str(a) for a in argv]
        if node is not None:
            case['node'] = [str(a) for a in node]
        if reload is not None:
            case['reload'] = str(reload)
        cases.append(case)

    # data loss
    add('train_out_bag_metadata', 'error', ['train', bag, '--out', f'{bag}/metadata.yaml'])
    add('train_out_bag_storage', 'error', ['train', bag, '--out', f'{bag}/run.mcap'])
    add('train_out_equals_labels', 'error', ['train', bag, '--labels', base / 'seg.csv',
                                             '--out', base / 'seg.csv'])
    notbag = base / 'notbag'
    notbag.mkdir()
    (notbag / 'precious.txt').write_text('data\n')
    add('simulate_overwrite_not_a_bag', 'error',
        ['simulate', '--task', 'short', '--out', notbag, '--overwrite', '--no-progress'])
    leftover = base / 'rec.partial' / 'rec'
    leftover.mkdir(parents=True)
    (leftover / 'rec_0.mcap').write_bytes(b'\x89MCAP0\r\n' + b'\0' * 300)
    add('simulate_over_leftover_partial', 'error',
        ['simulate', '--task', 'short', '--out', base / 'rec', '--no-progress'],
        stderr_has='cf-recognition reindex')
    # a running node survives any model file
    for name, changes in (('labels_int', {'labels': 1}), ('training_list', {'training': [1]}),
                          ('metadata_str', {'metadata': 'x'}),
                          ('fit_report_int', {'fit_report': 3}),
                          ('training_unknown_key', {'training': {'bogus': 1}}),
                          ('deep', {'text': _deep(100_000)}),
                          ('labels_unknown', {'labels': ['unknown', 'fs', 'v-f']})):
        target = _model_with_metadata(fixtures, base / f'meta_{name}.npz', **changes)
        add(f'model_metadata_{name}', 'error', ['evaluate', target, bag], reload=target)
    with np.load(model, allow_pickle=False) as npz:
        members = {k: _npy(npz[k]) for k in npz.files}
    _write_members(base / 'lying.npz', dict(members,
                                            gmm_0_0_means=_npy_lying((10**6, 10**5), 300)))
    add('model_lying_header', 'error', ['evaluate', base / 'lying.npz', bag],
        reload=base / 'lying.npz')
    _write_members(base / 'bomb.npz', dict(members,
                                           gmm_0_0_covariances=_npy(np.zeros((40_000, 12, 12)))))
    add('model_zip_bomb', 'error', ['evaluate', base / 'bomb.npz', bag],
        reload=base / 'bomb.npz')
    from cf_recognition.core.model_io import content_sha256
    with np.load(model, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays['reference_quaternion_xyzw'] = np.array([1e308, 0.0, 0.0, 1.0])
    arrays['content_sha256'] = np.array(content_sha256(arrays), dtype=np.str_)
    _write_members(base / 'huge_reference.npz', {k: _npy(v) for k, v in arrays.items()})
    add('model_reference_quaternion_not_unit', 'error',
        ['evaluate', base / 'huge_reference.npz', bag], reload=base / 'huge_reference.npz')
    encrypted = bytearray(Path(model).read_bytes())
    entry = encrypted.find(b'PK\x01\x02')      # first central-directory entry
    encrypted[entry + 8] |= 0x1                  # its "encrypted" flag bit
    (base / 'encrypted.npz').write_bytes(bytes(encrypted))
    add('model_encrypted_member', 'error', ['evaluate', base / 'encrypted.npz', bag],
        reload=base / 'encrypted.npz')
    (base / 'zero.npz').symlink_to('/dev/zero')
    add('model_dev_zero', 'error', ['evaluate', base / 'zero.npz', bag],
        reload=base / 'zero.npz')
    os.mkfifo(base / 'pipe.npz')
    add('model_named_pipe', 'error', ['evaluate', base / 'pipe.npz', bag],
        reload=base / 'pipe.npz')
    # task files
    first = ('  - {cf: fs, gap_m: {floor: 0.02, wall_x: 0.04, wall_y: 0.05}, '
             'tilt_deg: [0, 0, 0], hold_s: HOLD}\n')
    one = first.replace('HOLD', '1')
    for name, text in (
            ('hold_1e6', 'waypoints:\n' + first.replace('HOLD', '1.0e+6')),
            ('hold_abc', 'waypoints:\n' + first.replace('HOLD', 'abc')),
            ('hold_list', 'waypoints:\n' + first.replace('HOLD', '[1]')),
            ('hold_nan', 'waypoints:\n' + first.replace('HOLD', '.nan')),
            ('move_nan', 'waypoints:\n' + one + '  - {gap_m: {floor: 0.01}, move_s: .nan}\n'),
            ('gap_nan', 'waypoints:\n' + one.replace('floor: 0.02', 'floor: .nan')),
            ('gap_null', 'waypoints:\n' + one.replace(
                '{floor: 0.02, wall_x: 0.04, wall_y: 0.05}', '{floor: null}')),
            ('tilt_letters', 'waypoints:\n' + one.replace('[0, 0, 0]', '[a, b, c]')),
            ('press_inf', 'waypoints:\n' + one
             + '  - {press_n: {floor: .inf}, move_s: 1, hold_s: 1}\n'),
            ('force_scale_inf', 'variation: {force_scale: [1, .inf]}\nwaypoints:\n' + one),
            ('wander_terms_1e8', 'variation: {wander_terms: 1.0e+8}\nwaypoints:\n' + one),
            ('variations_typo', 'variations: {}\nwaypoints:\n' + one),
            ('deep', _deep(100_000)),
            ('billion_laughs', _billion_laughs())):
        path = base / f'task_{name}.yaml'
        path.write_text(text)
        add(f'task_{name}', 'error', ['simulate', '--task', path, '--out', out / name,
                                      '--no-progress'])
    (base / 'task_binary.yaml').write_bytes(bytes(range(256)) * 4)
    add('task_binary', 'error', ['simulate', '--task', base / 'task_binary.yaml', '--out',
                                 out / 'binary', '--no-progress'])
    mismatch = base / 'task_mismatch.yaml'
    mismatch.write_text('waypoints:\n' + first.replace('HOLD', '0.3')
                        + '  - {cf: 3f-3f, gap_m: {floor: 0.01}, move_s: 0.3, hold_s: 0.5}\n')
    add('task_cf_contradicts_geometry', 'accepted',
        ['simulate', '--task', mismatch, '--out', out / 'mismatch', '--no-progress'],
        stderr_has='expects cf 3f-3f, but its geometry gave fs in')
    # bags
    for name, text in (('deep', _deep(100_000)), ('laughs', _billion_laughs())):
        copy = base / f'bag_{name}'
        shutil.copytree(bag, copy)
        (copy / 'metadata.yaml').write_text(text)
        add(f'bag_metadata_{name}', 'error', ['evaluate', model, copy])
    copy = base / 'bag_zstd'
    shutil.copytree(bag, copy)
    meta = (copy / 'metadata.yaml').read_text()
    (copy / 'metadata.yaml').write_text(
        meta.replace("compression_format: ''", 'compression_format: zstd')
        .replace("compression_mode: ''", 'compression_mode: MESSAGE'))
    add('bag_claims_zstd', 'error', ['evaluate', model, copy])
    copy = base / 'bag_wrong_type'
    shutil.copytree(bag, copy)
    (copy / 'metadata.yaml').write_text(meta.replace('  duration:\n    nanoseconds:',
                                                     '  duration:\n    nanoseconds: [1]\n'
                                                     '    x:', 1))
    add('bag_metadata_wrong_type', 'error', ['evaluate', model, copy])
    for name in ('fifo', 'zero'):
        copy = base / f'bag_storage_{name}'
        shutil.copytree(bag, copy)
        (copy / 'run.mcap').unlink()
        if name == 'fifo':
            os.mkfifo(copy / 'run.mcap')
        else:
            (copy / 'run.mcap').symlink_to('/dev/zero')
        add(f'bag_storage_{name}', 'error', ['evaluate', model, copy])
    for seed, index in ((1217001, 209), (1217002, 171)):
        # found by the campaign: an mcap whose message definition no longer parses (its text
        # quoted in a multi-line error) and a record length of 2^64 (OverflowError)
        case_dir = base / f'bag_campaign_{seed}_{index}'
        case_dir.mkdir()
        found = _bag_case(_rng('bag', seed, index), fixtures, case_dir)
        add(f'bag_campaign_{seed}_{index}', 'error', found['argv'])
    os.mkfifo(base / 'bag_fifo.mcap')
    add('bag_is_a_fifo', 'error', ['evaluate', model, base / 'bag_fifo.mcap'])
    os.mkfifo(base / 'task_fifo.yaml')
    add('task_is_a_fifo', 'error', ['simulate', '--task', base / 'task_fifo.yaml', '--out',
                                    out / 'fifo'])
    os.mkfifo(base / 'seg_fifo.csv')
    add('segmentation_is_a_fifo', 'error', ['train', bag, '--labels', base / 'seg_fifo.csv',
                                            '--out', out / 'fifo.npz'])
    # segmentation files
    for name, suffix, text in (
            ('unknown_label', '.csv', 'start,end,cf\n0,3,fs\n3,6,unknown\n'),
            ('deep', '.yaml', _deep(100_000)), ('laughs', '.yaml', _billion_laughs()),
            ('big_field', '.csv', '0,1,' + 'y' * 200_000 + '\n')):
        path = base / f'seg_{name}{suffix}'
        path.write_text(text)
        add(f'segmentation_{name}', 'error', ['train', bag, '--labels', path, '--out',
                                              out / f'{name}.npz'])
    (base / 'seg.csv').write_bytes(b'\xef\xbb\xbfstart,end,cf\n0,2,fs\n2,4,v-f\n4,6,f-f\n')
    add('segmentation_excel_bom_accepted', 'accepted',
        ['train', bag, '--labels', base / 'seg.csv', '--out', out / 'bom.npz',
         '--components', '2'])
    # the same data twice, or tested on itself: allowed, never silent
    add('train_same_bag_twice', 'accepted', ['train', bag, bag, '--out', out / 'twice.npz',
                                             '--components', '2'],
        stderr_has='given twice as training data')
    add('calibration_is_training', 'accepted',
        ['train', bag, '--out', out / 'cal.npz', '--components', '2', '--calibration', bag],
        stderr_has='both training and calibration data')
    add('compare_test_is_train', 'accepted', ['compare', '--train', bag, '--test', bag,
                                              '--components', '2'],
        stderr_has='both training and test data')
    # command lines
    afile = base / 'afile.txt'
    afile.write_text('keep\n')
    add('train_out_replaces_a_text_file', 'error', ['train', bag, '--out', afile])
    add('seed_negative', 'error', ['train', bag, '--out', out / 's.npz', '--seed', '-1'])
    add('reg_covar_inf', 'error', ['train', bag, '--out', out / 'r.npz', '--reg-covar', 'inf'])
    add('evaluate_plots_is_file', 'error', ['evaluate', model, bag, '--plots', afile])
    add('evaluate_plots_unwritable', 'error', ['evaluate', model, bag, '--plots',
                                               '/proc/plots'])
    add('plot_run_txt', 'error', ['plot-run', bag, '--out', out / 'x.txt'])
    add('plot_run_missing_dir', 'error', ['plot-run', bag, '--out', base / 'missing' / 'x.png'])
    add('plot_run_dir', 'error', ['plot-run', bag, '--out', base])
    add('simulate_out_file_overwrite', 'error', ['simulate', '--task', 'short', '--out', afile,
                                                 '--overwrite', '--no-progress'])
    (base / 'nomatch.csv').write_text('start,end,cf\n0,6,zz\n')
    add('evaluate_no_label_of_the_model', 'error', ['evaluate', model, bag, '--labels',
                                                    base / 'nomatch.csv'])
    # node start
    add('node_malformed_p', 'error', node=['recognizer', '--ros-args', '-p', 'foo'])
    add('node_missing_params_file', 'error',
        node=['recognizer', '--ros-args', '--params-file', base / 'none.yaml'])
    add('node_broken_params_file', 'error',
        node=['recognizer', '--ros-args', '--params-file', afile])
    add('node_undeclared_parameter', 'error',
        node=['recognizer', '--ros-args', '-p', f'model_path:={model}', '-p', 'smothing:=hmm'],
        stderr_has="did you mean 'smoothing'")
    add('node_unknown_parameter', 'error',
        node=['recognizer', '--ros-args', '-p', f'model_path:={model}', '-p', 'foo:=1'])
    cases += output_cases(root, fixtures, base, add)
    cases += reader_cases(root, fixtures, base, add)
    return cases


#: file systems mounted for the cases (root only): (kind, mount point)
MOUNTS: list[tuple[str, Path]] = []


def _mount(kind: str, path: Path) -> Path | None:
    """A small real file system at ``path``: 'full' (a tmpfs filled up), 'readonly' (a
    read-only bind mount); None when it cannot be made here (not root, no mount)."""
    import subprocess
    if os.geteuid() != 0 or not shutil.which('mount'):
        return None
    if os.path.ismount(path):
        subprocess.run(['umount', '-l', str(path)], capture_output=True, check=False)
    path.mkdir(parents=True, exist_ok=True)
    if kind == 'full':
        done = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=256k', 'tmpfs', str(path)],
                              capture_output=True, check=False)
        if done.returncode:
            return None
        with contextlib.suppress(OSError), open(path / 'filler', 'wb') as fh:
            while True:
                fh.write(b'\0' * 4096)
                fh.flush()
    else:
        for args in (['mount', '--bind', str(path), str(path)],
                     ['mount', '-o', 'remount,ro,bind', str(path)]):
            if subprocess.run(args, capture_output=True, check=False).returncode:
                subprocess.run(['umount', '-l', str(path)], capture_output=True, check=False)
                return None
    MOUNTS.append((kind, path))
    return path


def release_mounts() -> None:
    """Unmount what ``_mount`` mounted."""
    import subprocess
    while MOUNTS:
        _, path = MOUNTS.pop()
        subprocess.run(['umount', '-l', str(path)], capture_output=True, check=False)


def output_cases(root: Path, fixtures: dict, base: Path, add) -> list[dict]:
    """Every output option aimed at an input, at a file of another kind, into a read-only
    folder, onto a full disk and with a name too long: each one clear line, nothing lost.
    They get their own copy of the bag and the model: a guard that fails destroys that copy
    (its data_loss verdict), never the inputs of the other cases."""
    own = base / 'output_inputs'
    own.mkdir()
    bag, model = str(own / 'run'), str(own / 'model.npz')
    shutil.copytree(fixtures['bag'], bag)
    shutil.copy2(fixtures['model'], model)
    out = base / 'out'
    sequence = ' '.join(LABELS)
    label = ['label', bag, '--sequence', sequence, '--min-fit', '0']
    for name, target in (('storage', f'{bag}/run.mcap'), ('metadata', f'{bag}/metadata.yaml'),
                         ('model', model)):
        add(f'evaluate_predictions_onto_{name}', 'error',
            ['evaluate', model, bag, '--predictions', target])
        add(f'label_out_onto_{name}', 'error', [*label, '--out', target, '--no-plot'])
        add(f'label_plot_onto_{name}', 'error', [*label, '--out', out / f'p_{name}.csv',
                                                 '--plot', target])
    add('label_model_out_is_the_model', 'error', [*label, '--model', model, '--out', model])
    link = base / 'into_bag.png'
    link.symlink_to(f'{bag}/run.mcap')
    add('label_plot_symlink_into_bag', 'error', [*label, '--out', out / 'link.csv', '--plot',
                                                 link])
    add('label_out_dotdot_into_bag', 'error',
        [*label, '--out', f'{bag}/../{Path(bag).name}/run.mcap', '--no-plot'])
    os.link(model, base / 'hardlink.csv')
    add('label_out_hardlink_to_model', 'error', [*label, '--model', model, '--out',
                                                 base / 'hardlink.csv', '--no-plot'])
    afile = base / 'afile.txt'
    add('evaluate_predictions_replaces_a_text_file', 'error',
        ['evaluate', model, bag, '--predictions', afile])
    add('label_out_replaces_a_text_file', 'error', [*label, '--out', afile, '--no-plot'])
    add('label_plot_not_png', 'error', [*label, '--out', out / 'npz.csv', '--plot',
                                        out / 'M.npz'])
    add('label_sequence_reserved_unknown', 'error', ['label', bag, '--sequence', 'fs unknown fs',
                                                     '--out', out / 'u.csv'])
    add('label_sequence_reserved_other', 'error', ['label', bag, '--sequence', 'fs other fs',
                                                   '--out', out / 'o.csv'])
    demo = base / 'demo_out'
    demo.mkdir()
    (demo / 'model.npz').write_text('not a model\n')
    add('demo_out_holds_a_file_that_is_no_model', 'error', ['demo', '--out', demo])
    add('plot_run_out_onto_bag', 'error', ['plot-run', bag, '--out', f'{bag}/x.png'])
    add('reindex_output_inside_input', 'error', ['reindex', bag, '-o', f'{bag}/again'])
    add('reindex_output_in_proc', 'error', ['reindex', bag, '-o', '/proc/x'])
    long = 'n' * 250
    places = {'long': out}
    for kind in ('readonly', 'full'):
        mounted = _mount(kind, root / 'mounts' / kind)
        if mounted is not None:
            places[kind] = mounted
    for kind, folder in places.items():
        stem = long if kind == 'long' else 'x'
        add(f'{kind}_simulate', 'error', ['simulate', '--task', 'short', '--out',
                                          folder / f'{stem}', '--no-progress'])
        add(f'{kind}_reindex_output', 'error', ['reindex', bag, '-o', folder / f'{stem}'])
        add(f'{kind}_evaluate_predictions', 'error',
            ['evaluate', model, bag, '--predictions', folder / f'{stem}.csv'])
        add(f'{kind}_label_out', 'error', [*label, '--out', folder / f'{stem}.csv',
                                           '--no-plot'])
        if kind != 'full':     # a PNG on a full disk: plot-run's below is the same writer
            add(f'{kind}_label_plot', 'error', [*label, '--out', out / f'{kind}_plot.csv',
                                                '--plot', folder / f'{stem}.png'])
        add(f'{kind}_plot_run_out', 'error', ['plot-run', bag, '--out',
                                              folder / f'{stem}.png'])
        add(f'{kind}_train_out', 'error', ['train', bag, '--out', folder / f'{stem}.npz',
                                           '--components', '2'])
        if kind == 'readonly':  # a folder of 250 bytes is a valid folder name
            add(f'{kind}_evaluate_plots', 'error', ['evaluate', model, bag, '--plots',
                                                    folder / stem])
        if kind != 'long':
            add(f'{kind}_demo_out', 'error', ['demo', '--out', folder / stem])
    return []


def reader_cases(root: Path, fixtures: dict, base: Path, add) -> list[dict]:
    """Readers that must not hang, grow or trace back: each bag a reader is given."""
    from cf_recognition.io.bagio import BagWriter
    bag, model = fixtures['bag'], fixtures['model']
    meta = (Path(bag) / 'metadata.yaml').read_text()
    copy = base / 'bag_paths_int'
    shutil.copytree(bag, copy)
    (copy / 'metadata.yaml').write_text(re.sub(r'relative_file_paths:\n(  - .*\n)+',
                                               'relative_file_paths: 5\n', meta))
    add('info_relative_file_paths_int', 'error', ['info', copy])
    add('play_relative_file_paths_int', 'error', ['play', copy])
    for name, sources in (('int', [1, 2]), ('nul', ['a\0b']), ('dict', {'a': 1})):
        target = _model_with_metadata(fixtures, base / f'sources_{name}.npz', sources=sources)
        add(f'evaluate_model_sources_{name}', None, ['evaluate', target, bag])
    add('fri_error_lag_1e300', 'error', ['fri-error', bag, '--lag-s', '1e300'])
    add('train_max_pose_age_1e300', 'error', ['train', bag, '--out', base / 'out' / 'age.npz',
                                              '--pairing', 'hold', '--max-pose-age-s', '1e300'])
    add('train_pair_tolerance_1e300', 'error', ['train', bag, '--out', base / 'out' / 't.npz',
                                                '--pair-tolerance-s', '1e300'])
    add('play_remap_bad_name', 'error', ['play', bag, '--remap', '/fri/wrench:=bad name!'])
    add('play_a_model_file', 'error', ['play', model])
    add('play_storage_fifo', 'error', ['play', base / 'bag_storage_fifo'])
    add('fri_error_storage_fifo', 'error', ['fri-error', base / 'bag_storage_fifo'])
    zero = base / 'bag_metadata_dev_zero'
    shutil.copytree(bag, zero)
    (zero / 'metadata.yaml').unlink()
    (zero / 'metadata.yaml').symlink_to('/dev/zero')
    add('play_metadata_dev_zero', 'error', ['play', zero])
    add('fri_error_metadata_dev_zero', 'error', ['fri-error', zero])
    torn = base / 'bag_overwritten_mid_file'
    shutil.copytree(bag, torn)
    data = bytearray((torn / 'run.mcap').read_bytes())
    data[len(data) // 2:len(data) // 2 + 64] = b'\xff' * 64
    (torn / 'run.mcap').write_bytes(bytes(data))
    add('fri_error_mcap_overwritten_mid_file', 'error', ['fri-error', torn])
    add('info_mcap_overwritten_mid_file', None, ['info', torn])
    empty, one = base / 'bag_empty', base / 'bag_one_message'
    BagWriter(empty).close()
    with BagWriter(one) as writer:
        writer.write_fri_sample(1_000_000_000, [0.0] * 6, [0.5, 0.0, 0.3], [0, 0, 0, 1], 'fs')
    for name, path in (('empty', empty), ('one_message', one)):
        add(f'play_loop_{name}', 'error', ['play', path, '--loop', '--no-progress'])
    add('play_loop_offset_past_the_end', 'error', ['play', bag, '--loop', '--start-offset',
                                                   '100', '--no-progress'])
    add('label_empty_bag_names_no_segmentation_file', 'error',
        ['label', empty, '--sequence', 'fs v-f', '--out', base / 'out' / 'empty.csv'])
    os.mkfifo(base / 'labels_fifo.csv')
    add('labels_fifo_is_a_named_pipe', 'error', ['train', bag, '--labels',
                                                 base / 'labels_fifo.csv', '--out',
                                                 base / 'out' / 'lf.npz'],
        stderr_has='named pipe')
    return []


def _output_case(rng, fixtures: dict, case_dir: Path) -> dict:
    """An output option of a command aimed at something it must not replace, or at a name
    the file system refuses."""
    bag, model = fixtures['bag'], fixtures['model']
    afile = case_dir / 'afile.txt'
    afile.write_text('keep me\n')
    link = case_dir / 'link'
    link.symlink_to(f'{bag}/run.mcap')
    hard = case_dir / 'hard'
    os.link(model, hard)
    targets = {'storage': f'{bag}/run.mcap', 'metadata': f'{bag}/metadata.yaml',
               'model': model, 'bag': bag, 'text file': str(afile),
               'symlink into the bag': str(link), 'hard link to the model': str(hard),
               'dotdot into the bag': f'{bag}/../{Path(bag).name}/x',
               'long name': str(case_dir / 'out' / ('n' * 252)), 'proc': '/proc/x',
               'missing folder': str(case_dir / 'missing' / 'x')}
    what = str(rng.choice(sorted(targets)))
    target = targets[what]
    command = str(rng.choice(['evaluate', 'label-out', 'label-plot', 'plot-run', 'reindex',
                              'train', 'simulate']))
    suffix = {'evaluate': '.csv', 'label-out': '.csv', 'label-plot': '.png',
              'plot-run': '.png', 'train': '.npz'}.get(command, '')
    if what == 'long name':
        target += suffix
    (case_dir / 'out').mkdir(exist_ok=True)
    label = ['label', bag, '--sequence', ' '.join(LABELS), '--min-fit', '0']
    argv = {'evaluate': ['evaluate', model, bag, '--predictions', target],
            'label-out': [*label, '--out', target, '--no-plot'],
            'label-plot': [*label, '--out', str(case_dir / 'out' / 's.csv'), '--plot', target],
            'plot-run': ['plot-run', bag, '--out', target],
            'reindex': ['reindex', bag, '-o', target],
            'train': ['train', bag, '--out', target, '--components', '2'],
            'simulate': ['simulate', '--task', 'short', '--out', target, '--no-progress',
                         '--overwrite']}[command]
    return {'argv': argv, 'note': f'{command} onto {what}'}


GENERATORS = {'model': _model_case, 'bag': _bag_case, 'segmentation': _segmentation_case,
              'task': _task_case, 'cli': _cli_case, 'node': _node_case,
              'output': _output_case}


def make_cases(cls: str, seed: int, n: int, root: Path, fixtures: dict) -> list[dict]:
    """``n`` cases of class ``cls`` from ``seed``, their files under ``root/cases``."""
    cases = []
    for index in range(n):
        case_dir = root / 'cases' / f'{cls}_{seed}_{index}'
        if case_dir.exists():
            shutil.rmtree(case_dir)
        case_dir.mkdir(parents=True)
        case = GENERATORS[cls](_rng(cls, seed, index), fixtures, case_dir)
        case.update({'id': case_dir.name, 'cls': cls, 'dir': str(case_dir)})
        cases.append(case)
    return cases


# ------------------------------------------------------------------------------- runner

def _snapshot(root: Path) -> dict[str, str]:
    """path -> digest of every file under ``root`` outside any ``out`` folder."""
    found = {}
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = [d for d in dirnames if d != 'out' and not d.endswith('.partial')]
        for name in filenames:
            p = os.path.join(dirpath, name)
            try:
                if os.path.islink(p) or not os.path.isfile(p):
                    found[p] = 'special'
                    continue
                with open(p, 'rb') as fh:
                    found[p] = hashlib.sha256(fh.read()).hexdigest()
            except OSError:
                found[p] = 'unreadable'
    return found


_NOISE = (re.compile(r'^\[(ERROR|WARN|INFO)\] \[\d+\.\d+\] \[rcl\]: '),   # rcl's own C log
          re.compile(r'^reading .*messages'),                                # progress bar
          re.compile(r'^pybullet build time'),
          re.compile(r'^warning: '))


def judge(status, stderr: str, timed_out: bool, memory: bool, changed: list[str],
          node_error: str = '') -> str:
    """The verdict of one case (see the module docstring)."""
    if changed:
        return 'data_loss'
    if node_error:
        return 'node_died'
    if memory:
        return 'memory'
    if timed_out:
        return 'hang'
    if 'Traceback (most recent call last)' in stderr:
        return 'traceback'
    if status == 0:
        return 'accepted'
    lines = [ln for ln in re.split(r'[\r\n]+', stderr) if ln.strip()]
    # argparse prints its usage (lines from 'usage:' on, indented continuations) first
    lines = [ln for ln in lines if not ln.startswith('usage:') and not ln.startswith(' ')]
    lines = [ln for ln in lines if not any(p.search(ln) for p in _NOISE)]
    return 'error' if len(lines) == 1 and 'error' in lines[0] else 'multiline'


class _Alarm(Exception):
    pass


def _run_cli(argv: list[str]) -> int:
    from cf_recognition.cli import main
    try:
        return main(argv)
    except SystemExit as exc:   # argparse
        return exc.code if isinstance(exc.code, int) else 1


def _run_node(args: list[str], state: dict) -> int:
    from cf_recognition.ros import recognizer_node
    original = recognizer_node.RecognizerNode.__init__

    def marked(self, *a, **kw):
        original(self, *a, **kw)
        state['started'] = True   # constructed: a valid start, stopped by the timer below
        signal.setitimer(signal.ITIMER_REAL, NODE_RUN_S)

    recognizer_node.RecognizerNode.__init__ = marked
    try:
        return recognizer_node.main(args)
    finally:
        recognizer_node.RecognizerNode.__init__ = original


class _LiveNode:
    """One running recognizer (own context and domain) that every model case is reloaded
    into, through ``model_path`` and ``~/reload_model``: both must refuse and keep the model."""

    def __init__(self, model: str):
        import rclpy
        from rclpy.parameter import Parameter

        from cf_recognition.ros.recognizer_node import RecognizerNode
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0')))
        self.node = RecognizerNode(context=self.context, parameter_overrides=[
            Parameter('model_path', value=model)])
        self.Parameter = Parameter
        self.good = model

    def reload(self, path: str) -> str:
        """'' when the node survived both ways with a consistent model, else what went wrong."""
        from std_srvs.srv import Trigger
        node = self.node
        before = node.engine.model_id
        try:
            result = node.set_parameters([self.Parameter('model_path', value=path)])[0]
            if result.successful:       # a valid mutation: back to the good model
                node.set_parameters([self.Parameter('model_path', value=self.good)])
            elif node.engine.model_id != before:
                return 'refused model_path change swapped the model'
            node._settings['model_path'] = path
            response = node._on_reload(Trigger.Request(), Trigger.Response())
            if not response.success and node.engine.model_id != before:
                return 'failed reload swapped the model'
        except BaseException as err:   # noqa: BLE001 - any escape is the failure measured
            return f'{type(err).__name__}: {err}'[:300]
        finally:
            node._settings['model_path'] = self.good
            if node.engine.model_id != before:
                node.set_parameters([self.Parameter('model_path', value=self.good)])
        return ''

    def close(self):
        import rclpy
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def run_cases(root: Path, cases: list[dict]) -> list[dict]:
    """Run ``cases`` in this process (the runner subprocess); one result per case."""
    def on_alarm(signum, frame):
        raise _Alarm()

    signal.signal(signal.SIGALRM, on_alarm)
    live = None
    results = []
    for case in cases:
        started = time.perf_counter()
        before = _snapshot(root)
        stderr_file = Path(case['dir']) / '.stderr'
        saved_err, saved_out = os.dup(2), os.dup(1)
        status, timed_out, memory, node_error, state = None, False, False, '', {}
        with open(stderr_file, 'w+b') as capture:
            sys.stderr.flush()
            sys.stdout.flush()
            os.dup2(capture.fileno(), 2)
            os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
            try:
                signal.setitimer(signal.ITIMER_REAL, CASE_TIMEOUT_S)
                if 'node' in case:
                    if live is not None:   # one 'recognizer' per process at a time
                        live.close()
                        live = None
                    status = _run_node(case['node'], state)
                else:
                    status = _run_cli(case['argv'])
            except _Alarm:
                timed_out = not state.get('started')
                status = 0 if state.get('started') else None
            except MemoryError:
                memory = True
            except BaseException:   # noqa: BLE001 - an escape is a traceback, recorded
                traceback.print_exc()
                status = 1
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
                sys.stderr.flush()
                sys.stdout.flush()
                os.dup2(saved_err, 2)
                os.dup2(saved_out, 1)
                os.close(saved_err)
                os.close(saved_out)
            capture.seek(0)
            stderr = capture.read().decode('utf-8', 'replace')
        stderr_file.unlink()
        if case.get('reload'):
            # the same file loaded live (its log lines are the node's, not the verdict's)
            if live is None:
                live = _LiveNode(make_fixtures(root)['model'])
            signal.setitimer(signal.ITIMER_REAL, CASE_TIMEOUT_S)
            try:
                node_error = live.reload(case['reload'])
            except _Alarm:
                node_error = 'reload hung'
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
        after = _snapshot(root)
        changed = sorted(p for p in before if p != str(stderr_file)
                         and after.get(p) != before[p])
        verdict = judge(status, stderr, timed_out, memory, changed, node_error)
        if case.get('stderr_has') and case['stderr_has'] not in stderr and verdict in (
                'error', 'accepted'):
            verdict = 'wrong_message'
        if case.get('expect') and verdict in ('error', 'accepted') and verdict != case['expect']:
            verdict = 'expected_' + case['expect']
        results.append({'id': case['id'], 'cls': case['cls'], 'note': case.get('note', ''),
                        'verdict': verdict, 'status': status,
                        'stderr': stderr[-2000:], 'changed': changed[:5],
                        'node_error': node_error,
                        'seconds': round(time.perf_counter() - started, 3)})
    if live is not None:
        live.close()
    return results


def limit_memory(cap_bytes: int = MEMORY_CAP_BYTES) -> None:
    """Cap this process's address space at its current size plus ``cap_bytes``."""
    with open('/proc/self/statm') as fh:
        size = int(fh.read().split()[0]) * resource.getpagesize()
    limit = size + cap_bytes
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


def run_batch(root: Path, cases: list[dict], timeout_s: float | None = None) -> list[dict]:
    """Run ``cases`` in one runner subprocess; a runner that dies or overruns marks every case
    without a result ``crash`` (or ``hang``)."""
    import subprocess
    root = Path(root)
    cases_file, results_file = root / 'cases.json', root / 'results.json'
    cases_file.write_text(json.dumps(cases))
    results_file.unlink(missing_ok=True)
    if timeout_s is None:
        timeout_s = 60.0 + CASE_TIMEOUT_S * len(cases)
    verdict = 'crash'
    try:
        proc = subprocess.run([sys.executable, __file__, 'run', str(root), str(cases_file),
                               str(results_file)], capture_output=True, text=True,
                              timeout=timeout_s, cwd=root)
        detail = proc.stderr[-2000:]
    except subprocess.TimeoutExpired as err:
        verdict, detail = 'hang', str(err)
    results = json.loads(results_file.read_text()) if results_file.exists() else []
    done = {r['id'] for r in results}
    for case in cases:
        if case['id'] not in done:
            results.append({'id': case['id'], 'cls': case['cls'], 'note': case.get('note', ''),
                            'verdict': verdict, 'status': None, 'stderr': detail,
                            'changed': [], 'node_error': ''})
    return results


def main(argv: list[str]) -> int:
    """``fuzzing.py run ROOT CASES.json RESULTS.json``: the runner subprocess."""
    _, root, cases_file, results_file = argv
    os.environ.setdefault('OMP_NUM_THREADS', '1')
    os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
    # import everything a case may need before the cap, so the cap is on the work alone
    import rclpy  # noqa: F401

    import cf_recognition.cli.evaluator  # noqa: F401
    import cf_recognition.cli.trainer  # noqa: F401
    import cf_recognition.core.model_io  # noqa: F401
    import cf_recognition.io.dataset  # noqa: F401
    import cf_recognition.ros.recognizer_node  # noqa: F401
    import cf_sim_bridge.record  # noqa: F401
    cases = json.loads(Path(cases_file).read_text())
    limit_memory()
    results = run_cases(Path(root), cases)
    Path(results_file).write_text(json.dumps(results))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
