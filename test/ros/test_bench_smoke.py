"""Smoke test of ``bench/``: every benchmark runs in quick mode and reports finite numbers."""

import math
import os
import sys

import pytest

BENCH = os.path.join(os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..')), 'bench')


@pytest.fixture(scope='module')
def bench():
    """Import ``bench/run.py`` (it imports its siblings by name)."""
    sys.path.insert(0, BENCH)
    try:
        import run
        yield run
    finally:
        sys.path.remove(BENCH)


@pytest.fixture(scope='module')
def sections(bench):
    """
    Every benchmark's quick-mode section, run once for the module (timings never asserted).

    The ROS benchmarks start the installed node executables (`node_executable`: a colcon
    workspace's under ``colcon test``, the virtual environment's under ``make test``).
    """
    return {s.name: s for s in bench.run(quick=True)}


def _numbers(table):
    return [c.value for row in table.rows for c in row if c.value is not None]


def test_every_benchmark_produced_a_section(bench, sections):
    # all but the issue-13 goals run (bench.NOT_QUICK: 72 s of node processes even quick)
    assert list(sections) == [b.NAME for b in bench.BENCHMARKS if b.NAME not in bench.NOT_QUICK]
    assert bench.NOT_QUICK == ('executor_goals',)
    for name, section in sections.items():
        assert section.tables or section.notes, name
        assert math.isfinite(section.seconds)


def test_every_table_row_has_finite_numbers(sections):
    for name, section in sections.items():
        for table in section.tables:
            assert table.rows, (name, table.columns)
            for row in table.rows:
                values = [c.value for c in row if c.value is not None]
                assert values and any(math.isfinite(v) for v in values), (name, row)
            assert not any(math.isinf(v) for v in _numbers(table)), name


def test_observer_step_rows(sections):
    table = sections['observer_step'].tables[0]
    assert [row[0].text for row in table.rows] == ['10', '40']
    for row in table.rows:
        ours, before, dense = (row[i].value for i in (1, 2, 3))
        assert all(math.isfinite(v) and v > 0 for v in (ours, before, dense))


def test_offline_error_rows(sections):
    summary, errors = sections['offline_error'].tables
    assert len(summary.rows) == 6     # exact, exact before (expm), Radau and BDF at two atols
    exact = summary.rows[0]
    assert math.isfinite(exact[2].value) and exact[2].value > 0
    assert all(math.isfinite(c.value) for c in errors.rows[1][1:])   # exact's errors


def test_spectrum_rows(sections):
    summary, levels = sections['spectrum'].tables
    for row in summary.rows:
        assert math.isfinite(row[2].value) and math.isfinite(row[3].value)
    assert len(levels.rows) >= 2


def test_main_writes_markdown(bench, sections, tmp_path, monkeypatch):
    """``run.py --quick --only spectrum --output X``, on the section already run (not again)."""
    calls = []

    def cached_run(names=None, quick=False, log=None):
        calls.append((names, quick))
        return [sections[name] for name in names]

    monkeypatch.setattr(bench, 'run', cached_run)
    out = tmp_path / 'RESULTS.md'
    assert bench.main(['--quick', '--only', 'spectrum', '--output', str(out)]) == 0
    assert calls == [(['spectrum'], True)]
    text = out.read_text()
    assert text.startswith('# beam_observer benchmarks')
    assert "numpy's BLAS" in text and 'Quick mode' in text


def test_revision_prefix_runs_the_named_checkout(tmp_path, monkeypatch):
    """``revision_prefix.py``: ``find_executable`` finds its nodes; they import that tree."""
    import subprocess
    from beam_observer.ros.executables import find_executable
    repo = os.path.dirname(BENCH)
    monkeypatch.syspath_prepend(BENCH)
    import revision_prefix
    out = str(tmp_path / 'prefix')
    assert revision_prefix.main([out, repo]) == 0
    monkeypatch.setenv('AMENT_PREFIX_PATH', out)
    path = find_executable('plant_node')
    assert path == os.path.join(out, 'lib', 'beam_observer', 'plant_node')
    done = subprocess.run([path, '--ros-args', '-p', 'modes:=0'], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert f'beam_observer from {os.path.realpath(repo)}/beam_observer/' in done.stderr
    assert 'modes = 0' in done.stderr
    assert revision_prefix.main([str(tmp_path / 'p2'), str(tmp_path)]) == 2   # not a checkout
