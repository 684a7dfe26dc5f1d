"""``cf-recognition reindex BAG``: rebuild a bag whose writer died, so train/evaluate read it.

BAG is what a killed recorder (or ``simulate``) left: ``<out>.partial`` (or the bag folder or
storage file inside it), or any bag folder without a usable ``metadata.yaml`` or whose storage
file is damaged. A bag whose writer is still running is refused. A file cut short gives back
what precedes the cut; a whole mcap damaged inside gives back every chunk that is not (the
output says which kind it was). The rebuilt bag
goes to ``<out>`` (``<BAG>_reindexed`` for a folder not named ``*.partial``) unless
``--output`` says otherwise; BAG itself is never changed or removed.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from cf_recognition.io.bagio import STORAGES

HELP = 'rebuild a bag whose writer died (SIGKILL, power cut, full disk) into a readable one'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('bag', type=Path, help='<out>.partial folder, bag folder or storage file')
    parser.add_argument('-o', '--output', type=Path, default=None,
                        help='bag to create (default: <out> for <out>.partial, else '
                             '<BAG>_reindexed); must not exist')
    parser.add_argument('--storage', choices=sorted(STORAGES), default=None,
                        help='storage of the rebuilt bag (default: that of BAG)')


def run(args: argparse.Namespace) -> int:
    from cf_recognition.io.reindex import reindex
    output, found = reindex(args.bag, args.output, args.storage)
    counts = ', '.join(f'{topic}: {n}' for topic, n in sorted(found.counts().items()))
    print(f'reindexed {found.source} -> {output}: {len(found.messages)} message(s) ({counts})')
    if found.truncated:
        print(f'  the file was cut short (its writer ended before closing it): '
              f'{found.truncated}')
    if found.damaged:
        lost = '' if found.expected_messages is None else \
            f'; {found.expected_messages - len(found.messages)} of its ' \
            f'{found.expected_messages} messages lost'
        print(f'  the file is whole but damaged inside: skipped {len(found.damaged)} '
              f'damaged part(s){lost}: ' + '; '.join(found.damaged[:5]))
    print(f'  {args.bag} is unchanged: remove it once {output} is checked')
    return 0
