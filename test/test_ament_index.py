"""The installed package in the ament index, as ``ros2 run`` / ``ros2 launch`` look it up.

Whichever prefix of AMENT_PREFIX_PATH holds the package (the embedded venv after
``make venv``, or a colcon install), it is laid out as colcon does: the index marker,
``share/cf_recognition/{package.xml,config,launch}``, and the executables in
``lib/cf_recognition/``. Checked with ament_index_python only (no ros2cli), then one
executable is started from there.
"""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

ament = pytest.importorskip('ament_index_python.packages')

REPO = Path(__file__).resolve().parents[1]
PACKAGE = 'cf_recognition'
EXECUTABLES = ('recognizer', 'lwr_sim', 'recorder')
HINT = 'run `make venv` (it registers the venv prefix in the ament index)'


def _share() -> Path:
    try:
        return Path(ament.get_package_share_directory(PACKAGE))
    except ament.PackageNotFoundError as err:
        pytest.fail(f'{PACKAGE} is not in the ament index of {os.environ.get("AMENT_PREFIX_PATH")}'
                    f': {HINT} ({err})')


def test_the_package_is_indexed_with_its_share_files():
    from ament_index_python.resources import get_resources

    assert PACKAGE in get_resources('packages'), HINT
    share = _share()
    assert (share / 'package.xml').read_bytes() == (REPO / 'package.xml').read_bytes()
    for name in ('recognizer.yaml', 'lwr_sim.yaml', 'recorder.yaml'):
        assert (share / 'config' / name).read_bytes() == (REPO / 'config' / name).read_bytes()
    # the launch file finds its parameter files the way it does at launch time
    launch = share / 'launch' / 'demo.launch.py'
    assert launch.read_bytes() == (REPO / 'launch' / 'demo.launch.py').read_bytes()
    assert (Path(ament.get_package_share_directory(PACKAGE)) / 'config' / 'recognizer.yaml'
            ).is_file()
    assert Path(ament.get_package_prefix(PACKAGE)) == share.parents[1]


def test_the_executables_are_where_ros2_run_looks():
    lib = Path(ament.get_package_prefix(PACKAGE)) / 'lib' / PACKAGE
    found = {p.name for p in lib.iterdir() if p.is_file() and os.access(p, os.X_OK)} \
        if lib.is_dir() else set()
    assert set(EXECUTABLES) <= found, f'{lib} holds {sorted(found)}: {HINT}'


def test_an_indexed_executable_starts_and_says_what_is_missing(ros_domain_id):
    exe = Path(ament.get_package_prefix(PACKAGE)) / 'lib' / PACKAGE / 'recognizer'
    if not exe.exists():
        pytest.fail(f'{exe} missing: {HINT}')
    done = subprocess.run([str(exe), '--ros-args', '-p', 'model_path:=/nonexistent/m.npz'],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert 'recognizer: error:' in done.stderr and 'does not exist' in done.stderr
