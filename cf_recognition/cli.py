"""``cf-recognition``: the offline command line (simulate, train, evaluate, compare, ...).

Each subcommand lives in its own module, imported only when that subcommand runs, so
``cf-recognition train`` never pays for PyBullet and ``simulate`` never for matplotlib.
A subcommand module provides::

    HELP: str                                   # one line for ``cf-recognition --help``
    def add_arguments(parser: argparse.ArgumentParser) -> None
    def run(args: argparse.Namespace) -> int    # exit status

Errors the user can cause are ``CFRecognitionError``: printed as one line, exit status 2.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from cf_recognition.errors import CFRecognitionError

#: subcommand -> module implementing it (see the module docstring for the contract)
SUBCOMMANDS: dict[str, str] = {
    'simulate': 'cf_sim_bridge.record',
    'plot-run': 'cf_sim_bridge.plot_run',
    'train': 'cf_recognition.trainer',
    'evaluate': 'cf_recognition.evaluator',
    'compare': 'cf_recognition.compare',
    'demo': 'cf_recognition.demo',
}


def _load(name: str):
    return importlib.import_module(SUBCOMMANDS[name])


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='cf-recognition',
        description='EM-GMM contact-formation recognition: simulate, train, evaluate, compare.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    # Import only the module of the subcommand asked for; list the others by name.
    wanted = next((a for a in argv if not a.startswith('-')), None)
    for name in SUBCOMMANDS:
        if name == wanted:
            module = _load(name)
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
    try:
        return int(args._run(args) or 0)
    except CFRecognitionError as err:
        print(f'cf-recognition {args.command}: error: {err}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'cf-recognition {args.command}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
