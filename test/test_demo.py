"""The main job end to end (``cf-recognition demo --quick``): real simulator, recognizer and
recorder processes over DDS on loopback, in a ROS domain of the test's own.

``--quick`` trains on a headless task B run and runs the live task B for at most 20 s.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from cf_recognition.io.dataset import load_dataset

#: lowest live CSR accepted from a model trained on one other run (the quick demo's task B)
LIVE_CSR_FLOOR = 0.85


def _demo(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, '-m', 'cf_recognition.cli', 'demo', '--quick', '--no-plots',
         '--out', str(out), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=dict(os.environ))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie still answers kill(0): look at its state
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != 'Z'


def test_quick_demo_recognises_live_and_every_process_exits(tmp_path, ros_domain_id):
    proc = _demo(tmp_path / 'demo', '--train-seeds', '1', '3')
    output, _ = proc.communicate(timeout=240)
    assert proc.returncode == 0, output[-3000:]
    summary = json.loads((tmp_path / 'demo' / 'summary.json').read_text())
    assert summary['exit_codes'] == {'lwr_sim': 0, 'recognizer': 0, 'recorder': 0}, output[-3000:]
    assert not any(_alive(pid) for pid in summary['pids'].values())
    assert summary['live_samples_scored'] > 500, output[-3000:]
    assert summary['live_csr'] >= LIVE_CSR_FLOOR, output[-3000:]
    assert 'live CSR' in output
    assert [Path(b).name for b in summary['train_bags']] == ['train_B_seed1', 'train_B_seed3']
    # The recorder's bag of the live run is readable and holds the live samples.
    live = load_dataset([summary['live_bag']])
    assert len(live.labels) >= summary['live_samples_scored'] * 0.9


def test_ctrl_c_stops_every_process_and_keeps_the_bag_readable(tmp_path, ros_domain_id):
    # one demonstration: this test is about stopping, not about the model
    proc = _demo(tmp_path / 'demo', '--train-seeds', '1')
    deadline = time.monotonic() + 180
    seen = []
    for line in proc.stdout:  # wait until the live phase has scored 100 samples
        seen.append(line)
        scored = re.search(r'CSR .* over (\d+) samples', line)
        if scored and not line.startswith('live') and int(scored.group(1)) >= 100:
            break
        assert time.monotonic() < deadline, ''.join(seen)[-3000:]
    proc.send_signal(signal.SIGINT)
    rest, _ = proc.communicate(timeout=90)
    output = ''.join(seen) + rest
    assert proc.returncode == 130, output[-3000:]
    summary = json.loads((tmp_path / 'demo' / 'summary.json').read_text())
    assert summary['interrupted'] is True
    assert set(summary['pids']) == {'lwr_sim', 'recognizer', 'recorder'}
    assert not any(_alive(pid) for pid in summary['pids'].values())
    live = load_dataset([summary['live_bag']])
    assert len(live.labels) > 50


def test_the_live_run_must_not_be_a_training_run(tmp_path, capsys):
    from cf_recognition import cli

    assert cli.main(['demo', '--out', str(tmp_path / 'demo'), '--train-seeds', '1', '2',
                     '--live-seed', '2']) == 2
    assert 'also a training seed' in capsys.readouterr().err
