"""package.xml declares exactly the rosdep keys the package needs, each for a stated reason.

Every key below was checked by hand against ros/rosdistro (jazzy/distribution.yaml for ROS
packages, rosdep/python.yaml for the python3-* keys), so ``rosdep install --from-paths src
--ignore-src -y`` resolves all of them; no test reads rosdistro. The second test ties the keys
to the code: every third-party module the installed package or its launch file imports must
be covered by a key (threadpoolctl, which has none, is optional, and so is scikit-learn).
"""
from __future__ import annotations

import ast
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: rosdep key -> (dependency tag, why the package needs it)
EXPECTED_KEYS = {
    'rclpy': ('exec_depend', 'the nodes (cf_recognition/ros, cf_sim_bridge/sim_node.py)'),
    'rcl_interfaces': ('exec_depend', 'ParameterDescriptor, ranges, SetParametersResult '
                       '(ros/node_params.py, the nodes)'),
    'lifecycle_msgs': ('exec_depend', 'managed recognizer and recorder: rclpy.lifecycle '
                       'serves lifecycle_msgs services (managed:=true)'),
    'builtin_interfaces': ('exec_depend', 'builtin_interfaces/Time stamps (ros/ros_convert.py)'),
    'geometry_msgs': ('exec_depend', 'fri/wrench WrenchStamped, fri/pose PoseStamped'),
    'std_msgs': ('exec_depend', 'String contact formations'),
    'std_srvs': ('exec_depend', 'Trigger of ~/reload_model'),
    'diagnostic_msgs': ('exec_depend', '/diagnostics, ~/posterior, ~/log_likelihoods'),
    'sensor_msgs': ('exec_depend', 'JointState of ~/posterior_values, ~/log_likelihood_values, '
                    '~/contact_formation_stamped'),
    'launch': ('exec_depend', 'launch/demo.launch.py'),
    'launch_ros': ('exec_depend', 'launch/demo.launch.py (launch_ros.actions.Node)'),
    'ament_index_python': ('exec_depend', 'launch/demo.launch.py finds config/ in the share'),
    'python3-numpy': ('exec_depend', 'all numerics'),
    'python3-scipy': ('exec_depend', 'linear algebra, special functions, rotations'),
    'python3-yaml': ('exec_depend', 'task files, model metadata, params files'),
    'python3-matplotlib': ('exec_depend', 'evaluate/plot-run plots (imported lazily)'),
    'python3-rosbags-pip': ('exec_depend', 'rosbag2 reading/writing without a ROS install '
                            '(io/bagio.py); no Debian package, rosdep uses pip'),
    'python3-pybullet-pip': ('exec_depend', 'the simulator (cf_sim_bridge); no Debian package, '
                             'rosdep uses pip'),
    'python3-pytest': ('test_depend', 'the test suite (colcon test)'),
    'python3-sklearn': ('test_depend', 'reference implementation the GMM tests compare with'),
}

#: top-level import name -> the rosdep key that provides it
IMPORT_KEYS = {
    'rclpy': 'rclpy', 'rcl_interfaces': 'rcl_interfaces', 'lifecycle_msgs': 'lifecycle_msgs',
    'builtin_interfaces': 'builtin_interfaces', 'geometry_msgs': 'geometry_msgs',
    'std_msgs': 'std_msgs', 'std_srvs': 'std_srvs', 'diagnostic_msgs': 'diagnostic_msgs',
    'sensor_msgs': 'sensor_msgs',
    'launch': 'launch', 'launch_ros': 'launch_ros', 'ament_index_python': 'ament_index_python',
    'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib', 'rosbags': 'python3-rosbags-pip',
    'pybullet': 'python3-pybullet-pip', 'pybullet_data': 'python3-pybullet-pip',
}
#: imports with no rosdep key, and how the package does without them
OPTIONAL_IMPORTS = {
    'threadpoolctl': 'cf_recognition/core/blas.py: a no-op limit without it',
    'sklearn': "only compare's SGB baseline (a one-line error without it); a test_depend",
}
DEPEND_TAGS = ('depend', 'build_depend', 'exec_depend', 'test_depend', 'build_export_depend')


def _declared() -> dict[str, str]:
    root = ET.parse(ROOT / 'package.xml').getroot()
    declared: dict[str, str] = {}
    for tag in DEPEND_TAGS:
        for element in root.findall(tag):
            assert element.text not in declared, f'{element.text} declared twice'
            declared[element.text.strip()] = tag
    return declared


def test_every_declared_key_is_expected_with_its_reason():
    declared = _declared()
    assert declared == {key: tag for key, (tag, _) in EXPECTED_KEYS.items()}
    assert 'python3-threadpoolctl' not in declared  # no such rosdep key


def _third_party_imports(paths: list[Path]) -> dict[str, set[str]]:
    """Top-level imported module -> files importing it (stdlib and own packages left out)."""
    own = {'cf_recognition', 'cf_sim_bridge'}
    found: dict[str, set[str]] = {}
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split('.')[0]
                if top not in sys.stdlib_module_names and top not in own:
                    found.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return found


def test_every_import_of_the_installed_code_has_a_key():
    paths = [p for package in ('cf_recognition', 'cf_sim_bridge')
             for p in (ROOT / package).rglob('*.py')] + sorted((ROOT / 'launch').glob('*.py'))
    declared = _declared()
    missing = {name: sorted(files) for name, files in _third_party_imports(paths).items()
               if name not in OPTIONAL_IMPORTS
               and (name not in IMPORT_KEYS or IMPORT_KEYS[name] not in declared)}
    assert not missing, f'imports without a rosdep key in package.xml: {missing}'


def test_fits_run_without_threadpoolctl_and_give_the_same_model():
    """threadpoolctl hidden: the BLAS limit is a no-op and the EM fit is unchanged."""
    script = (
        'import sys\n'
        'if sys.argv[1] == "hide":\n'
        '    sys.modules["threadpoolctl"] = None\n'
        'import numpy as np\n'
        'from cf_recognition.core import blas\n'
        'from cf_recognition.core.mixture import GaussianMixture\n'
        'X = np.random.default_rng(20).normal(size=(300, 4))\n'
        'g = GaussianMixture(n_components=2, random_state=0).fit(X)\n'
        'print(blas.HAVE_THREADPOOLCTL, repr(g.means_.round(12).tolist()))\n')
    env = dict(os.environ, OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1')
    runs = {mode: subprocess.run([sys.executable, '-c', script, mode], capture_output=True,
                                 text=True, env=env, timeout=120, check=True).stdout.split(' ', 1)
            for mode in ('hide', 'keep')}
    assert runs['hide'][0] == 'False' and runs['keep'][0] == 'True'
    assert runs['hide'][1] == runs['keep'][1]
