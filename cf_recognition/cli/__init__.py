"""``cf-recognition``: the offline command line (simulate, train, evaluate, compare, ...).

Each subcommand lives in its own module, imported only when that subcommand runs, so
``cf-recognition train`` never pays for PyBullet and ``simulate`` never for matplotlib.
A subcommand module provides::

    HELP: str                                   # one line for ``cf-recognition --help``
    def add_arguments(parser: argparse.ArgumentParser) -> None
    def run(args: argparse.Namespace) -> int    # exit status

Other packages add subcommands through the ``cf_recognition.commands`` entry-point group
(``name = package.module``): the simulator registers ``simulate``, ``plot-run`` and ``demo``
this way, so this package never imports it (docs/architecture.md, "Layers").

Errors the user can cause are ``CFRecognitionError``: printed as one line, exit status 2.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from importlib.metadata import entry_points

from cf_recognition.errors import CFRecognitionError

#: entry-point group through which other packages register subcommands
COMMAND_GROUP = 'cf_recognition.commands'

#: this package's own subcommands -> the module implementing each
BUILTIN_SUBCOMMANDS: dict[str, str] = {
    'train': 'cf_recognition.cli.trainer',
    'evaluate': 'cf_recognition.cli.evaluator',
    'compare': 'cf_recognition.cli.compare',
    'info': 'cf_recognition.cli.info',
    'label': 'cf_recognition.cli.label',
    'reindex': 'cf_recognition.cli.reindex',
}


def subcommands() -> dict[str, str]:
    """Every subcommand name -> its module: the built-in ones, then the registered ones."""
    found = dict(BUILTIN_SUBCOMMANDS)
    for ep in entry_points(group=COMMAND_GROUP):
        found.setdefault(ep.name, ep.value)
    return found


def _load(module: str):
    return importlib.import_module(module)


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='cf-recognition',
        description='EM-GMM contact-formation recognition: simulate, train, evaluate, compare.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    # Import only the module of the subcommand asked for; list the others by name.
    wanted = next((a for a in argv if not a.startswith('-')), None)
    for name, module_name in subcommands().items():
        if name == wanted:
            module = _load(module_name)
            p = sub.add_parser(name, help=module.HELP, description=module.HELP)
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
        else:
            sub.add_parser(name, help=f'(see cf-recognition {name} --help)', add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    args._argv = ['cf-recognition', *argv]     # the command line, for --docs provenance
    try:
        return int(args._run(args) or 0)
    except CFRecognitionError as err:
        print(f'cf-recognition {args.command}: error: {err}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'cf-recognition {args.command}: interrupted', file=sys.stderr)
        return 130


