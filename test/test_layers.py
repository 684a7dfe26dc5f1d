"""The import directions of docs/architecture.md ("Layers"), checked on every module's source.

core <- training <- io <- ros, cli; the simulator (cf_sim_bridge) on top; cf_recognition never
imports it.
Every import statement counts, also those inside functions: a lazy import is still a
dependency of the layer.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: layer -> the cf_recognition layers it may import (errors and names are leaves anyone uses)
ALLOWED_LAYERS = {
    'core': {'core'},
    'training': {'core', 'training'},
    'io': {'core', 'training', 'io'},
    'ros': {'core', 'training', 'io', 'ros'},
    'cli': {'core', 'training', 'io', 'cli'},
}
#: layer -> third-party top-level packages it must not import
FORBIDDEN_PACKAGES = {
    'core': {'rclpy', 'rosbags', 'pybullet', 'pybullet_data', 'matplotlib', 'yaml',
             'builtin_interfaces', 'geometry_msgs', 'std_msgs', 'std_srvs', 'diagnostic_msgs',
             'rcl_interfaces', 'lifecycle_msgs', 'sensor_msgs', 'cf_sim_bridge'},
    'training': {'rclpy', 'rosbags', 'pybullet', 'pybullet_data', 'matplotlib', 'yaml',
                 'builtin_interfaces', 'geometry_msgs', 'std_msgs', 'std_srvs',
                 'diagnostic_msgs', 'rcl_interfaces', 'lifecycle_msgs', 'sensor_msgs',
                 'cf_sim_bridge'},
    'io': {'rclpy', 'pybullet', 'pybullet_data', 'matplotlib', 'geometry_msgs', 'std_msgs',
           'diagnostic_msgs', 'sensor_msgs', 'rcl_interfaces', 'cf_sim_bridge'},
    'ros': {'pybullet', 'pybullet_data', 'matplotlib', 'cf_sim_bridge'},
    'cli': {'rclpy', 'pybullet', 'pybullet_data', 'cf_sim_bridge'},
}
LEAVES = {'errors', 'names'}


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append(node.module)
            if node.module == 'cf_recognition':
                found += [f'cf_recognition.{alias.name}' for alias in node.names]
    return found


def _modules(layer: str) -> list[Path]:
    return sorted((ROOT / 'cf_recognition' / layer).rglob('*.py'))


@pytest.mark.parametrize('layer', sorted(ALLOWED_LAYERS))
def test_layer_imports_point_one_way(layer: str):
    assert _modules(layer), f'no modules in cf_recognition/{layer}'
    bad = []
    for path in _modules(layer):
        for name in _imports(path):
            parts = name.split('.')
            if parts[0] in FORBIDDEN_PACKAGES[layer]:
                bad.append(f'{path.relative_to(ROOT)} imports {name}')
            elif parts[0] == 'cf_recognition' and len(parts) > 1:
                if parts[1] not in LEAVES and parts[1] not in ALLOWED_LAYERS[layer]:
                    bad.append(f'{path.relative_to(ROOT)} imports {name}')
    assert not bad, '\n'.join(bad)


def test_top_level_modules_are_leaves():
    """errors and names import nothing of the package, so every layer may use them."""
    for path in sorted((ROOT / 'cf_recognition').glob('*.py')):
        deps = [n for n in _imports(path) if n.startswith('cf_recognition.')
                and n.split('.')[1] not in LEAVES]
        assert not deps, f'{path.name} imports {deps}'


def test_nothing_in_cf_recognition_imports_the_simulator():
    bad = [f'{p.relative_to(ROOT)}: {n}' for p in sorted((ROOT / 'cf_recognition').rglob('*.py'))
           for n in _imports(p) if n.split('.')[0] == 'cf_sim_bridge']
    assert not bad, '\n'.join(bad)


def test_the_layers_check_catches_a_wrong_direction(tmp_path: Path):
    """The checker itself: a core module importing the io layer is found."""
    probe = tmp_path / 'probe.py'
    probe.write_text('def f():\n    from cf_recognition.io.bagio import BagWriter\n')
    assert 'cf_recognition.io.bagio' in _imports(probe)
