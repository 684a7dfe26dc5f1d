"""Every output of every command: never an input, never a file of another kind, written whole
or not at all; a read-only folder, a full disk and a name too long are one line (exit 2), with
nothing lost. Real file systems (a tiny tmpfs, a read-only bind mount: root only, skipped
elsewhere), real bags and models.
"""
from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fuzzing  # noqa: E402
from fs_limits import fill, read_only_folder, tiny_filesystem  # noqa: E402

from cf_recognition.cli import main as cli_main  # noqa: E402
from cf_recognition.errors import DatasetError  # noqa: E402
from cf_recognition.io.bagio import BagWriter  # noqa: E402
from cf_recognition.io.bagread import open_bag  # noqa: E402

SEQUENCE = ' '.join(fuzzing.LABELS)
#: label with its fit check off: these tests are about its outputs
LABEL = ('label', '--min-fit', '0')


@pytest.fixture(scope='module')
def inputs(tmp_path_factory) -> dict:
    """A small real bag (3 CFs) and a model trained on it."""
    return fuzzing.make_fixtures(tmp_path_factory.mktemp('guards'))


def _digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(folder).iterdir()) if p.is_file()}


def _one_line_error(capsys, *argv) -> str:
    status = cli_main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith('reading ')
             and not ln.startswith('warning: ') and not ln.startswith('pybullet')]
    assert status == 2, (argv, status, err)
    assert len(lines) == 1 and 'Traceback' not in err, err
    return lines[0]


def test_no_output_replaces_or_writes_into_an_input(inputs, tmp_path, capsys):
    bag, model = Path(inputs['bag']), inputs['model']
    before, model_digest = _digests(bag), hashlib.sha256(Path(model).read_bytes()).hexdigest()
    link = tmp_path / 'plot.png'
    link.symlink_to(bag / 'run.mcap')
    hard = tmp_path / 'hard.csv'
    os.link(model, hard)
    label = [*LABEL, bag, '--sequence', SEQUENCE]
    for argv in (['evaluate', model, bag, '--predictions', bag / 'run.mcap'],
                 ['evaluate', model, bag, '--predictions', bag / 'metadata.yaml'],
                 ['evaluate', model, bag, '--predictions', model],
                 [*label, '--out', bag / 'run.mcap', '--no-plot'],
                 [*label, '--out', bag / 'metadata.yaml', '--no-plot'],
                 [*label, '--model', model, '--out', model],
                 [*label, '--out', tmp_path / 's.csv', '--plot', link],
                 [*label, '--model', model, '--out', hard, '--no-plot'],
                 [*label, '--out', f'{bag}/../{bag.name}/x.csv', '--no-plot'],
                 ['plot-run', bag, '--out', bag / 'x.png'],
                 ['reindex', bag, '-o', bag / 'again']):
        _one_line_error(capsys, *argv)
    assert _digests(bag) == before
    assert hashlib.sha256(Path(model).read_bytes()).hexdigest() == model_digest
    assert link.is_symlink() and not list(tmp_path.glob('.*.tmp'))


def test_an_output_of_another_kind_is_never_replaced(inputs, tmp_path, capsys):
    bag, model = inputs['bag'], inputs['model']
    text = tmp_path / 'notes.csv'
    text.write_text('my notes\n')
    png = tmp_path / 'notes.png'
    png.write_text('not a png\n')
    demo = tmp_path / 'demo'
    demo.mkdir()
    (demo / 'model.npz').write_text('not a model\n')
    _one_line_error(capsys, 'evaluate', model, bag, '--predictions', text)
    _one_line_error(capsys, *LABEL, bag, '--sequence', SEQUENCE, '--out', text, '--no-plot')
    _one_line_error(capsys, *LABEL, bag, '--sequence', SEQUENCE, '--out', tmp_path / 's.csv',
                    '--plot', png)
    _one_line_error(capsys, 'plot-run', bag, '--out', png)
    assert 'not a model' in _one_line_error(capsys, 'demo', '--out', demo)
    assert text.read_text() == 'my notes\n' and png.read_text() == 'not a png\n'
    assert (demo / 'model.npz').read_text() == 'not a model\n'
    # an output of its own kind is replaced, whole
    predictions = tmp_path / 'p.csv'
    assert cli_main(['evaluate', model, bag, '--predictions', str(predictions)]) == 0
    first = predictions.read_text()
    assert cli_main(['evaluate', model, bag, '--predictions', str(predictions)]) == 0
    assert predictions.read_text() == first and first.startswith('stamp_ns,true,predicted')


def test_names_too_long_with_the_writers_suffix_are_one_line(inputs, tmp_path, capsys):
    bag, model = inputs['bag'], inputs['model']
    name = 'n' * 250     # a valid name, but not with '.partial' or a temporary suffix
    assert 'too long' in _one_line_error(capsys, 'simulate', '--task', 'short', '--out',
                                         tmp_path / name, '--no-progress')
    assert 'too long' in _one_line_error(capsys, 'evaluate', model, bag, '--predictions',
                                         tmp_path / f'{name}.csv')
    assert 'too long' in _one_line_error(capsys, *LABEL, bag, '--sequence', SEQUENCE, '--out',
                                         tmp_path / f'{name}.csv', '--no-plot')
    assert 'too long' in _one_line_error(capsys, 'reindex', bag, '-o', tmp_path / name)
    assert 'too long' in _one_line_error(capsys, 'plot-run', bag, '--out',
                                         tmp_path / f'{name}.png')
    assert list(tmp_path.iterdir()) == []


def test_outputs_into_a_read_only_folder_are_one_line(inputs, tmp_path, capsys):
    bag, model = inputs['bag'], inputs['model']
    with read_only_folder(tmp_path / 'ro') as ro:
        for argv in (['evaluate', model, bag, '--predictions', ro / 'p.csv'],
                     ['evaluate', model, bag, '--plots', ro / 'plots'],
                     [*LABEL, bag, '--sequence', SEQUENCE, '--out', ro / 's.csv'],
                     [*LABEL, bag, '--sequence', SEQUENCE, '--out', tmp_path / 's.csv',
                      '--plot', ro / 's.png'],
                     ['plot-run', bag, '--out', ro / 'f.png'],
                     ['reindex', bag, '-o', ro / 'again'],
                     ['simulate', '--task', 'short', '--out', ro / 'sim', '--no-progress'],
                     ['demo', '--out', ro / 'demo']):
            line = _one_line_error(capsys, *argv)
            assert 'read-only' in line or 'not writable' in line, line
        assert list(ro.iterdir()) == []


def test_file_outputs_on_a_full_disk_keep_what_was_there(inputs, tmp_path, capsys):
    bag, model = inputs['bag'], inputs['model']
    with tiny_filesystem(tmp_path / 'full', 256) as full:
        assert cli_main(['evaluate', model, bag, '--predictions', str(full / 'p.csv')]) == 0
        old = (full / 'p.csv').read_bytes()
        fill(full)
        for argv in (['evaluate', model, bag, '--predictions', full / 'p.csv'],
                     ['evaluate', model, bag, '--predictions', full / 'new.csv'],
                     [*LABEL, bag, '--sequence', SEQUENCE, '--out', full / 's.csv',
                      '--no-plot'],
                     ['plot-run', bag, '--out', full / 'f.png']):
            assert 'disk is full' in _one_line_error(capsys, *argv)
        assert (full / 'p.csv').read_bytes() == old
        assert sorted(p.name for p in full.iterdir()) == ['filler', 'p.csv']   # no 0-byte PNG


def _embedded_metadata(bag: Path, storage: str) -> dict | None:
    """The copy of the metadata a storage file holds (rosbag2's mcap Metadata record
    'rosbag2', or the sqlite3 ``metadata`` table's last row), parsed; None without one."""
    import sqlite3
    import struct

    if storage == 'sqlite3':
        with sqlite3.connect(f'file:{next(bag.glob("*.db3"))}?mode=ro', uri=True) as conn:
            rows = conn.execute('SELECT metadata FROM metadata').fetchall()
        return yaml.safe_load(rows[-1][0]) if rows else None
    data = next(bag.glob('*.mcap')).read_bytes()
    found, at = None, 8                                       # after the magic
    while at + 9 <= len(data):
        op, length = data[at], struct.unpack_from('<Q', data, at + 1)[0]
        body = data[at + 9:at + 9 + length]
        if op == 0x0C:
            n = struct.unpack_from('<I', body)[0]
            if body[4:4 + n] == b'rosbag2':
                entries, k = body[8 + n:], 0
                while k < len(entries):
                    key_n = struct.unpack_from('<I', entries, k)[0]
                    key = entries[k + 4:k + 4 + key_n]
                    k += 4 + key_n
                    value_n = struct.unpack_from('<I', entries, k)[0]
                    if key == b'serialized_metadata':
                        found = yaml.safe_load(entries[k + 4:k + 4 + value_n].decode())
                    k += 4 + value_n
        if op == 0x0F:                                        # DataEnd
            break
        at += 9 + length
    return found


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_bag_on_a_full_disk_keeps_every_flushed_message_readable(tmp_path, storage):
    with tiny_filesystem(tmp_path / 'full', 320) as full:
        writer = BagWriter(full / 'run', storage=storage, flush_period_s=0.05)
        with pytest.raises(DatasetError, match='disk is full') as err:
            with writer:
                for k in range(100_000):
                    writer.write_fri_sample(k * 10_000_000, [1.0] * 6, [0.5, 0.0, 0.3],
                                            [0.0, 0.0, 0.0, 1.0], 'fs')
        assert 'kept as a readable, incomplete bag' in str(err.value)
        assert not (full / 'run').exists()
        partial = full / 'run.partial' / 'run'
        meta = yaml.safe_load((partial / 'metadata.yaml').read_text())
        info = meta['rosbag2_bagfile_information']
        with open_bag(partial) as reader:
            counts = {c.topic: 0 for c in reader.connections}
            for conn, _, _ in reader.messages():
                counts[conn.topic] += 1
        assert sum(counts.values()) == writer.flushed == info['message_count'] > 0
        assert {t['topic_metadata']['name']: t['message_count']
                for t in info['topics_with_message_count']} == counts
        # The storage file's own copy of the metadata says the same (rosbag2 reads it when
        # metadata.yaml is gone: `ros2 bag reindex`).
        assert _embedded_metadata(partial, storage) == info


def test_simulate_sqlite3_on_a_full_disk_keeps_the_partial_bag(tmp_path, capsys):
    with tiny_filesystem(tmp_path / 'full', 400) as full:
        line = _one_line_error(capsys, 'simulate', '--task', 'short', '--storage', 'sqlite3',
                               '--out', full / 'run', '--no-progress')
        assert 'disk is full' in line and 'readable' in line, line
        partial = full / 'run.partial' / 'run'
        with open_bag(partial) as reader:
            assert reader.message_count > 0
