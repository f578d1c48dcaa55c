"""
The bench rows of an older revision beside this checkout's, from one run.

Usage::

    .venv/bin/python bench/before_after.py [--old-tree /tmp/oldmain] [--old-rev aeda403]
        [--new-tree DIR] [--rows observer_step offline_error spectrum zoh_jitter replay]
        [--rounds 2] [--quick]

Each round runs every row (``bench/run.py --only ROW``) once with the old
checkout's ``beam_observer`` and bench scripts and once with this one's,
alternating which goes first, so both meet the same machine (this one is
shared and noisy).  Both are started the same way, ``python -P`` with
``PYTHONPATH`` set to the checkout and the editable install's finder removed
(as `bench_node_cpu` does), and each prints the file it imported
``beam_observer`` from, checked against the tree.  The old tree is a
detached worktree of ``--old-rev``, made if missing.

The report pairs the tables of a row by their header and their data rows by
the first cell; for every cell that holds a time (``ns``, ``us``, ``ms``,
``s``) in both, it gives the old and the new median over the rounds and the
median of the per-round ratio new / old (below 1: the new tree is faster).
Cells that are ratios or accuracies are not compared: they are the row's own
baseline comparisons, which each tree reports in its own table.  The timed
baselines of a row (Radau, expm per step, the finite-element model ...) are
compared too: where their code did not change, their after / before says how
far the machine drifted between the two runs.
"""

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
NEW_TREE = os.path.dirname(HERE)
OLD_TREE = '/tmp/oldmain'
OLD_REV = 'aeda403'
ROWS = ('observer_step', 'offline_error', 'spectrum', 'zoh_jitter', 'replay')
ISOLATE = ('import sys; sys.meta_path[:] = [f for f in sys.meta_path if "Editable" not in '
           'getattr(f, "__name__", type(f).__name__)]; ')
LAUNCH = (ISOLATE + 'import runpy, beam_observer; '
          'print("beam_observer from", beam_observer.__file__, flush=True); '
          'sys.path.insert(0, {bench!r}); sys.argv = [{run!r}] + {argv!r}; '
          'runpy.run_path({run!r}, run_name="__main__")')
UNITS = {'ns': 1e-9, 'us': 1e-6, 'ms': 1e-3, 's': 1.0}
TIME = re.compile(r'^(?:>\s*)?([0-9.]+(?:e[+-]?\d+)?)\s*(ns|us|ms|s)$')


def ensure_tree(tree, rev):
    """Make `tree` a detached worktree of `rev` of this repository if it is missing."""
    if not os.path.isdir(tree):
        subprocess.run(['git', '-C', NEW_TREE, 'worktree', 'add', '--detach', tree, rev],
                       check=True)


def run_row(tree, row, quick, out):
    """Run one row of `tree`'s bench into `out`; return the file ``beam_observer`` came from."""
    env = dict(os.environ, PYTHONPATH=tree)
    argv = ['--only', row, '--output', out] + (['--quick'] if quick else [])
    code = LAUNCH.format(bench=os.path.join(tree, 'bench'),
                         run=os.path.join(tree, 'bench', 'run.py'), argv=argv)
    proc = subprocess.run([sys.executable, '-P', '-c', code], env=env, cwd=tree,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f'{row} in {tree} failed: {proc.stderr[-800:]}')
    origin = proc.stdout.split('beam_observer from ', 1)[1].split('\n', 1)[0]
    if not os.path.realpath(origin).startswith(os.path.realpath(tree) + os.sep):
        raise RuntimeError(f'{row}: beam_observer imported from {origin}, not from {tree}')
    return origin


def tables(markdown):
    """Return ``{header: {first cell: [cells]}}`` for the markdown tables of `markdown`."""
    found, header, rows = {}, None, None
    for line in markdown.splitlines() + ['']:
        if line.startswith('|'):
            cells = [c.strip() for c in line.strip().strip('|').split('|')]
            if header is None:
                header, rows = tuple(cells), {}
            elif not all(set(c) <= set('-: ') for c in cells):
                rows[cells[0]] = cells
        elif header is not None:
            found[header] = rows
            header = None
    return found


def seconds(cell):
    """Return the time in `cell` in seconds, or None if it is not a time."""
    m = TIME.match(cell.replace('\u00a0', ' '))
    return float(m.group(1)) * UNITS[m.group(2)] if m else None


def compare(rounds):
    """
    Pair the timed cells of the old and new tables of each round.

    Parameters
    ----------
    rounds : list of (dict, dict)
        Per round, the `tables` of the old and of the new run of one row.

    Returns
    -------
    list of tuple
        ``(header column, first cell, old median s, new median s, median new/old)``.

    """
    pairs = {}
    for old, new in rounds:
        for header, old_rows in old.items():
            new_rows = new.get(header)
            if new_rows is None:
                continue
            for key, old_cells in old_rows.items():
                new_cells = new_rows.get(key)
                if new_cells is None or len(new_cells) != len(old_cells):
                    continue
                for col, (a, b) in enumerate(zip(old_cells[1:], new_cells[1:]), start=1):
                    ta, tb = seconds(a), seconds(b)
                    if ta and tb:
                        pairs.setdefault((header[col], key), []).append((ta, tb))
    return [(col, key, statistics.median(a for a, _ in v), statistics.median(b for _, b in v),
             statistics.median(b / a for a, b in v)) for (col, key), v in pairs.items()]


def fmt(t):
    """Format seconds with a unit."""
    for unit in ('s', 'ms', 'us', 'ns'):
        if t >= UNITS[unit] or unit == 'ns':
            return f'{t / UNITS[unit]:.3g} {unit}'


def main(argv=None):
    """Run the rows of both trees in alternating rounds and print the comparison."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--old-tree', default=OLD_TREE)
    p.add_argument('--old-rev', default=OLD_REV)
    p.add_argument('--new-tree', default=NEW_TREE,
                   help='the tree to compare (default: this checkout; a worktree of a '
                        'commit keeps the run from seeing edits made meanwhile)')
    p.add_argument('--rows', nargs='+', default=list(ROWS))
    p.add_argument('--rounds', type=int, default=2)
    p.add_argument('--quick', action='store_true')
    args = p.parse_args(argv)
    ensure_tree(args.old_tree, args.old_rev)
    trees = {'old': args.old_tree, 'new': args.new_tree}
    revs = {k: subprocess.run(['git', '-C', t, 'rev-parse', '--short', 'HEAD'],
                              capture_output=True, text=True).stdout.strip()
            for k, t in trees.items()}
    results = {row: [] for row in args.rows}
    loads = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for row in args.rows:
                order = ('old', 'new') if (r % 2 == 0) else ('new', 'old')
                got = {}
                for which in order:
                    out = os.path.join(tmp, f'{row}_{which}_{r}.md')
                    loads.append(os.getloadavg()[0])
                    print(f'round {r + 1}/{args.rounds}: {row} ({which})', file=sys.stderr,
                          flush=True)
                    run_row(trees[which], row, args.quick, out)
                    with open(out) as f:
                        got[which] = tables(f.read())
                results[row].append((got['old'], got['new']))
    print(f'Bench rows before ({revs["old"] or args.old_rev}, {args.old_tree}) and after '
          f'({revs["new"]}, {args.new_tree}), {args.rounds} rounds alternating, '
          f'{"--quick, " if args.quick else ""}load average (1 min) '
          f'{min(loads):.1f}-{max(loads):.1f}.\n')
    for row in args.rows:
        rows = compare(results[row])
        print(f'### {row}\n')
        if not rows:
            print("(no timed cell common to both trees' tables)\n")
            continue
        print('| case | column | before | after | after / before |')
        print('| --- | --- | --- | --- | --- |')
        for col, key, a, b, ratio in rows:
            print(f'| {key} | {col} | {fmt(a)} | {fmt(b)} | {ratio:.2f}x |')
        print()
    return 0


if __name__ == '__main__':
    sys.exit(main())
