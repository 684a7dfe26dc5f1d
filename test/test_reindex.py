"""Crash-safe bag writing and ``cf-recognition reindex`` on real rosbag2 files (both storages).

A writer process is really SIGKILLed; files are cut at every kind of offset; a full disk is
a storage file whose writes fail with ENOSPC once a byte budget is spent.
"""
from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml
from rosbags.highlevel import AnyReader

from cf_recognition.cli import main as cli_main
from cf_recognition.errors import DatasetError
from cf_recognition.io.bagio import TYPESTORE, BagWriter
from cf_recognition.io.dataset import load_dataset
from cf_recognition.io.reindex import default_output, recover, reindex

START_NS = 1_700_000_000_000_000_000
PERIOD_NS = 10_000_000  # 100 Hz
LABELS = ('fs', 'v-f', 'f-f')


def _sample(bag: BagWriter, k: int) -> None:
    """Sample k of a 3-CF run: label, wrench and pose, log time = stamp."""
    label = LABELS[(k // 100) % len(LABELS)]
    bag.write_fri_sample(START_NS + k * PERIOD_NS, [float(k % 7), 0.5, -5.0, 0.01, 0.0, 0.0],
                         [0.5 + 1e-4 * (k % 13), 0.1, 0.3], [0.0, 0.0, 0.0, 1.0], label)


def _messages(bag: Path) -> list[tuple[str, int, bytes]]:
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        return [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]


_KILLED_WRITER = textwrap.dedent('''
    import os, signal, sys
    sys.path.insert(0, {test_dir!r})
    from test_reindex import _sample
    from cf_recognition.io.bagio import BagWriter
    bag = BagWriter({out!r}, storage={storage!r})
    for k in range({n}):
        _sample(bag, k)
    print(bag.flushed, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
''')


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_sigkilled_writer_loses_at_most_the_last_flush_period(tmp_path: Path, storage: str):
    n = 350  # 3.5 s of 100 Hz data; flushed every 0.5 s of log time
    out = tmp_path / 'run'
    script = _KILLED_WRITER.format(test_dir=str(Path(__file__).parent), out=str(out),
                                   storage=storage, n=n)
    proc = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    flushed = int(proc.stdout.split()[0])
    assert not out.exists() and (tmp_path / 'run.partial').is_dir()
    with pytest.raises(DatasetError, match='reindex'):
        load_dataset(tmp_path / 'run.partial' / 'run')

    assert cli_main(['reindex', str(tmp_path / 'run.partial')]) == 0
    messages = _messages(out)
    assert len(messages) == flushed
    wrench_times = sorted(t for topic, t, _ in messages if topic == '/fri/wrench')
    # Every sample more than one flush period older than the last one written is there.
    last_ns = START_NS + (n - 1) * PERIOD_NS
    expected = [START_NS + k * PERIOD_NS for k in range(n)
                if START_NS + k * PERIOD_NS < last_ns - 500_000_000]
    assert wrench_times[:len(expected)] == expected
    data = load_dataset(out)
    assert len(data.labels) == len(wrench_times)
    assert set(data.labels) == set(LABELS)
    assert (tmp_path / 'run.partial').is_dir()  # the input is kept


def _write_partial(tmp_path: Path, storage: str, n: int) -> BagWriter:
    bag = BagWriter(tmp_path / 'run', storage=storage)
    for k in range(n):
        _sample(bag, k)
    return bag


def test_a_file_cut_anywhere_gives_back_every_complete_chunk(tmp_path: Path):
    bag = _write_partial(tmp_path, 'mcap', 260)
    bag.flush()
    storage = bag.partial / 'run.mcap'
    full = storage.read_bytes()
    complete = recover(bag.partial)
    assert len(complete.messages) == 3 * 260  # all flushed, summary missing
    assert 'without its summary' in complete.truncated
    previous = -1
    for cut in sorted({0, 8, 9, 20, len(full) // 3, len(full) // 2, len(full) - 1,
                       *range(9, len(full), len(full) // 17)}):
        damaged = tmp_path / f'cut{cut}' / 'cut.mcap'
        damaged.parent.mkdir()
        damaged.write_bytes(full[:cut])
        found = recover(damaged.parent)
        n = len(found.messages)
        # A prefix of the messages, growing with the cut, never a decoding error.
        assert found.messages == complete.messages[:n]
        assert n >= previous
        previous = n
        assert found.truncated
    bag.close()


def test_reindex_of_a_finished_bag_rebuilds_it_message_for_message(tmp_path: Path):
    bag = _write_partial(tmp_path, 'sqlite3', 120)
    path = bag.close()
    out, found = reindex(path)
    assert out == tmp_path / 'run_reindexed' and not found.truncated
    assert _messages(out) == _messages(path)
    assert list(path.iterdir())  # the input bag is untouched
    with pytest.raises(DatasetError, match='exists'):
        reindex(path)


def test_reindex_refuses_what_it_cannot_rebuild(tmp_path: Path):
    with pytest.raises(DatasetError, match='does not exist'):
        reindex(tmp_path / 'nothing')
    (tmp_path / 'empty.partial' / 'empty').mkdir(parents=True)
    with pytest.raises(DatasetError, match='no .mcap or .db3'):
        reindex(tmp_path / 'empty.partial')
    (tmp_path / 'empty.partial' / 'empty' / 'empty.mcap').write_bytes(b'')
    with pytest.raises(DatasetError, match='no complete message.*empty'):
        reindex(tmp_path / 'empty.partial')
    (tmp_path / 'junk').mkdir()
    (tmp_path / 'junk' / 'junk.mcap').write_bytes(b'not an mcap at all')
    with pytest.raises(DatasetError, match='not an mcap'):
        reindex(tmp_path / 'junk')
    assert default_output(tmp_path / 'a.partial' / 'a' / 'a.mcap') == tmp_path / 'a'


class _FullDisk:
    """A file object whose writes fail with ENOSPC once ``budget`` bytes are written."""

    def __init__(self, real, budget: int):
        self.real, self.budget = real, budget

    def write(self, data) -> int:
        n = len(data)
        if n > self.budget:
            self.real.write(bytes(data)[:self.budget])  # the disk takes what fits
            self.real.flush()
            self.budget = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.budget -= n
        return self.real.write(data)

    def __getattr__(self, name):
        return getattr(self.real, name)


def test_a_full_disk_is_one_clear_error_and_the_bag_so_far_stays_readable(tmp_path: Path):
    bag = BagWriter(tmp_path / 'run')
    bag._storage.bio = _FullDisk(bag._storage.bio, budget=60_000)
    with pytest.raises(DatasetError, match='disk is full') as err:
        for k in range(2000):
            _sample(bag, k)
    assert 'cf-recognition reindex' in str(err.value)
    flushed = bag.flushed
    assert 0 < flushed < 3 * 2000
    with pytest.raises(DatasetError, match='disk is full'):
        _sample(bag, 2000)  # a dead writer refuses instead of writing half a sample
    with pytest.raises(DatasetError, match='disk is full'):
        bag.close()
    assert not (tmp_path / 'run').exists() and (tmp_path / 'run.partial').is_dir()
    # the flushed messages are a readable bag under the .partial name, its metadata theirs
    partial = tmp_path / 'run.partial' / 'run'
    assert len(load_dataset(partial).labels) == flushed // 3
    meta = yaml.safe_load((partial / 'metadata.yaml').read_text())
    assert meta['rosbag2_bagfile_information']['message_count'] == flushed
    out, found = reindex(tmp_path / 'run.partial')
    assert len(found.messages) == flushed
    assert len(load_dataset(out).labels) == flushed // 3


def test_reindex_keeps_the_recorded_qos(tmp_path: Path):
    """A latched topic stays reliable, transient local, depth 1 through reindex (both
    storages): a player offers it as it was recorded."""
    from cf_recognition.io.bagio import FIXTURE_TOPIC, LATCHED_QOS, POSE_TYPE, pose_cdr
    for storage in ('mcap', 'sqlite3'):
        bag = BagWriter(tmp_path / storage, storage=storage)
        bag.write(FIXTURE_TOPIC, POSE_TYPE, START_NS, pose_cdr(START_NS, [0, 0, 0],
                                                               [0, 0, 0, 1]), qos=LATCHED_QOS)
        for k in range(50):
            _sample(bag, k)
        out, found = reindex(bag.close())
        with AnyReader([out], default_typestore=TYPESTORE) as reader:
            qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        assert qos[FIXTURE_TOPIC] == list(LATCHED_QOS), (storage, qos)


def test_reindex_refuses_a_bag_whose_writer_is_alive(tmp_path: Path):
    bag = _write_partial(tmp_path, 'mcap', 120)
    bag.flush()
    with pytest.raises(DatasetError, match=f'being written by a live process .process '
                                           f'{os.getpid()}'):
        reindex(tmp_path / 'run.partial')
    assert not (tmp_path / 'run').exists()
    assert bag.close() == tmp_path / 'run'   # the writer finishes its own bag


def test_a_sigkilled_writer_leaves_no_lock(tmp_path: Path):
    """The lock goes with the process: after a SIGKILL reindex proceeds."""
    script = _KILLED_WRITER.format(test_dir=str(Path(__file__).parent),
                                   out=str(tmp_path / 'run'), storage='mcap', n=120)
    proc = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    out, found = reindex(tmp_path / 'run.partial')
    assert out == tmp_path / 'run' and found.messages


def test_reindex_tells_damage_inside_a_whole_file_from_a_cut_and_reads_past_it(
        tmp_path: Path):
    from cf_recognition.io.reindex import _mcap_summary
    bag = _write_partial(tmp_path, 'mcap', 400)     # 4 s: a chunk per 0.5 s
    path = bag.close()
    storage = path / 'run.mcap'
    data = bytearray(storage.read_bytes())
    total = len(_messages(path))
    chunks, count = _mcap_summary(memoryview(bytes(data)))
    assert count == total and len(chunks) >= 6
    offset, _length = sorted(chunks)[2]
    # the chunk's first inner record claims a length past the end of everything
    inner = offset + 1 + 8 + 8 + 8 + 8 + 4 + 4 + 8
    data[inner + 1:inner + 9] = (2**62).to_bytes(8, 'little')
    storage.write_bytes(bytes(data))
    found = recover(path)
    assert not found.truncated and len(found.damaged) == 1, (found.truncated, found.damaged)
    assert f'byte {offset}' in found.damaged[0]
    assert found.expected_messages == total
    kept = [t for t, _, _ in found.messages]
    # every chunk after the damaged one is there: the last sample's messages included
    assert max(kept) == START_NS + 399 * PERIOD_NS
    assert total * 0.6 < len(found.messages) < total
    out = tmp_path / 'rebuilt'
    assert cli_main(['reindex', str(path), '-o', str(out)]) == 0
    assert len(_messages(out)) == len(found.messages)


def test_a_leftover_reindexing_folder_gets_advice_that_works(tmp_path: Path, capsys):
    bag = _write_partial(tmp_path, 'mcap', 60)
    bag.flush()
    path = bag.close()
    staging = tmp_path / 'out.reindexing'
    (staging / 'out').mkdir(parents=True)
    assert cli_main(['reindex', str(path), '-o', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err
    assert f'rm -r {staging}' in err and '--overwrite' not in err
    assert len(err.strip().splitlines()) == 1
    import shutil
    shutil.rmtree(staging)
    assert cli_main(['reindex', str(path), '-o', str(tmp_path / 'out')]) == 0


def test_reindex_output_into_its_input_or_an_impossible_place_is_one_line(tmp_path: Path,
                                                                           capsys):
    path = _write_partial(tmp_path, 'mcap', 60).close()
    for output in (path / 'inside', Path('/proc/x'), tmp_path / ('n' * 250)):
        assert cli_main(['reindex', str(path), '-o', str(output)]) == 2, output
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and 'Traceback' not in err, err
    assert sorted(p.name for p in path.iterdir()) == ['metadata.yaml', 'run.mcap']
