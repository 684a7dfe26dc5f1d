"""The ROS-native launch description names executables, parameters and files that exist.

The launch packages are not on the package registry, so the file is checked by reading it:
every Node(...) it starts must be a console script of setup.py, every YAML it loads must be in
config/, and every parameter it sets must be one the node declares.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / 'launch' / 'demo.launch.py'


def _nodes() -> list[dict]:
    tree = ast.parse(LAUNCH.read_text())
    nodes = []
    for call in ast.walk(tree):
        if isinstance(call, ast.Call) and getattr(call.func, 'id', None) == 'Node':
            kw = {k.arg: k.value for k in call.keywords}
            params = kw['parameters']
            files = [n.value for n in ast.walk(params)
                     if isinstance(n, ast.Constant) and str(n.value).endswith('.yaml')]
            overrides = [k.value for d in ast.walk(params) if isinstance(d, ast.Dict)
                         for k in d.keys]
            nodes.append({'executable': ast.literal_eval(kw['executable']),
                          'name': ast.literal_eval(kw['name']), 'yaml': files,
                          'overrides': overrides})
    return nodes


def test_launch_file_starts_the_three_nodes_with_their_yaml():
    scripts = set(re.findall(r"'([\w-]+) = [\w.]+:main'", (ROOT / 'setup.py').read_text()))
    nodes = _nodes()
    assert {n['executable'] for n in nodes} == {'lwr_sim', 'recognizer', 'recorder'}
    for node in nodes:
        assert node['executable'] in scripts
        assert node['yaml'] == [f"{node['name']}.yaml"]
        config = yaml.safe_load((ROOT / 'config' / node['yaml'][0]).read_text())
        declared = config[node['name']]['ros__parameters']
        for key in node['overrides']:
            assert key in declared, f'{node["name"]} has no parameter {key!r}'
