"""
Row 4: the observer node's hot path over ROS vs a bare rclpy relay (N = 40).

Three processes per run, all on the wall clock and one private domain:

- a source publishes ``outputs`` samples (the plant's names, QoS and size,
  r = 5) stamped with the wall time of publishing, at each rate of a ladder
  for a few seconds, with a pause between rates;
- the node under test, alone in a `SingleThreadedExecutor`: the relay (a
  bare rclpy node that, for each sample, publishes a JointState the size of
  the estimate, 40 names with position and velocity, stamped with the
  sample's stamp, from one message filled in place: the floor of "receive a
  sample, publish an estimate"), the observer node as it is now, or the
  observer node with the callbacks and publishers of commit 238f165
  (`legacy_observer_node`, the "before");
- a sink subscribes ``estimate`` (reliable, depth 1000) and records each
  message's stamp and receive time.

Latency is receive time at the sink minus the sample's stamp: for the relay
the message carrying that very stamp; for the observer the first
``corrected`` estimate stamped at or after it (the estimate that includes
the sample).  The observer publishes from its timer at ``observer.rate``,
so its latency contains the wait for the next tick (up to one period);
samples also wait ``observer.reorder_window`` (2 ms by default) before they
are used.  The ladder runs with ``reorder_window = 0`` and the 1 kHz timer;
the extra runs show the defaults and a 4 kHz timer.  "Handled" counts the
samples the node took and folded in (relay: republished), from the node's
own counters, within 0.3 s of the end of each rate.  A rate is sustained
when at least 99 % of the samples are handled and the p99 latency stays
below 20 ms (no backlog).  CPU is ``/proc/PID/stat`` time per wall second.
The cases run one after another, in alternating order over two rounds;
both rounds are shown; the better round counts for throughput and latency
(noise only makes them worse), the median for CPU.
"""

import math
import os
import random
import sys
import time

import beam_observer.blas  # noqa: F401  (first: one BLAS thread)
from harness import Cell, Goal, interleave, Section, Table
import numpy as np
from ros_run import hotpath_run, segment_metrics

NAME = 'ros_hotpath'
TITLE = '4. ROS hot path: observer node vs a bare rclpy relay (N = 40)'
MODES = 40
KINDS = ('relay', 'observer', 'legacy')
LABEL = {'relay': 'relay (bare rclpy)', 'observer': 'observer node (now)',
         'legacy': 'observer node (before, 238f165)'}
LADDER_PARAMS = ('observer.reorder_window=0.0',)
SUSTAINED_HANDLED = 0.99
SUSTAINED_P99 = 0.020


def _us(seconds):
    return Cell(f'{seconds * 1e6:.0f} us', seconds) if math.isfinite(seconds) else Cell('n/a')


def _pct(fraction, digits=1):
    return Cell(f'{100 * fraction:.{digits}f} %', 100 * fraction) if math.isfinite(fraction) \
        else Cell('n/a')


def _ladder(rates, duration, rounds):
    per_kind = {k: [] for k in KINDS}
    for rnd in range(rounds):
        for kind in (KINDS if rnd % 2 == 0 else KINDS[::-1]):
            run = hotpath_run(kind, rates, duration, modes=MODES,
                              params=LADDER_PARAMS if kind != 'relay' else ())
            per_kind[kind].append([
                segment_metrics(run, seg, exact=kind == 'relay',
                                timer_rate=None if kind == 'relay' else 1000.0)
                for seg in run['segments']])
    combined = {}
    for kind, rounds_ in per_kind.items():
        combined[kind] = []
        for i in range(len(rates)):
            segs = [r[i] for r in rounds_]

            def med(key, segs=segs):
                return float(np.median([m[key] for m in segs]))
            combined[kind].append({
                'rate': rates[i], 'rounds': segs, 'handled': med('handled'),
                'handled_rate': med('handled_rate'),
                # machine noise only adds latency: the best round is the estimate
                'p50': min(m['p50'] for m in segs), 'p99': min(m['p99'] for m in segs),
                'missed': med('missed'), 'cpu': float(np.median([m['cpu'][0] for m in segs])),
                'sink_cpu': float(np.median([m['cpu'][1] for m in segs])),
                'callbacks': med('callbacks'), 'other': med('other')})
    return combined


def _sustained(m):
    return m['handled'] >= SUSTAINED_HANDLED and m['p99'] < SUSTAINED_P99


def _max_sustained(rows, rnd):
    """Highest sample rate handled without loss or backlog in round `rnd` (samples/s)."""
    return max((r['rounds'][rnd]['handled_rate'] for r in rows
                if _sustained(r['rounds'][rnd])), default=0.0)


def _per_round(rows, key, fmt):
    return ' / '.join(fmt(m[key]) for m in rows)


def callback_cost(quick):
    """
    Time one sample through the node's callbacks in-process (no DDS), now vs before.

    ``on_outputs`` then ``on_timer`` (which folds the sample in and publishes
    the estimate and the innovation) for samples 1 ms apart, on a node
    created in this process, with a subscriber to both topics in the same
    process; interleaved with the same for `LegacyObserverNode`.

    Returns
    -------
    dict of str to Timing

    """
    import rclpy
    from rclpy.parameter import Parameter
    from beam_observer.recorded.templates import JointStateTemplate
    from beam_observer.ros.messages import JointStateWriter
    from beam_observer.ros.observer_node import ObserverNode
    from legacy_observer_node import LegacyObserverNode
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    context = rclpy.Context()
    context.init(domain_id=random.randint(101, 160))
    overrides = [Parameter('modes', value=MODES), Parameter('observer.reorder_window', value=0.0)]
    nodes = {'now': ObserverNode(context=context, parameter_overrides=overrides),
             'before': LegacyObserverNode(context=context, parameter_overrides=overrides)}
    # a subscriber to what the timer publishes (never spun: the messages are
    # delivered and dropped), so that both nodes really publish
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    probe = rclpy.create_node('bench_probe', context=context)
    for topic in ('estimate', 'innovation'):
        probe.create_subscription(JointState, topic, lambda _m: None,
                                  qos_profile_sensor_data)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and not all(
            n.pub_estimate.get_subscription_count() and n.pub_innovation.get_subscription_count()
            for n in nodes.values()):
        time.sleep(0.02)
    y = np.random.default_rng(0).standard_normal(5) * 1e-3
    t0 = time.time_ns() - 3600 * 10**9
    cases = {}
    for name, node in nodes.items():
        # what each node's subscription hands its callback: the serialized bytes of a raw
        # take now (so the decode is in the figure), a typed message then
        if name == 'now':
            template = JointStateTemplate(node.output_names, n_position=len(node.output_names))

            def fill(stamp, y, template=template):
                return template.fill(stamp, position=y)
        else:
            fill = JointStateWriter(node.output_names).fill
        state = {'k': 0}

        def cycle(node=node, fill=fill, state=state):
            state['k'] += 1
            node.on_outputs(fill(t0 + state['k'] * 1_000_000, y))
            node.on_timer()
        cases[name] = cycle
    try:
        return interleave(cases, repeats=3 if quick else 15, target=0.02 if quick else 0.05)
    finally:
        for node in [*nodes.values(), probe]:
            node.destroy_node()
        context.try_shutdown()


def _profile_text(path, total_share=0.03, max_lines=40):
    """Trim a pyinstrument ``show_all`` call tree to frames over `total_share` of the time."""
    try:
        with open(path) as fh:
            lines = fh.read().splitlines()
    except OSError:
        return ''
    body = [ln for ln in lines if ln.strip() and ln.lstrip()[:1] in '|`-0123456789']
    total = None
    out = []
    for ln in body:
        head = ln.lstrip('|`- ')
        try:
            seconds = float(head.split()[0])
        except (ValueError, IndexError):
            continue
        total = total or seconds
        if seconds >= total_share * total:
            out.append(ln.replace('pybind11_detail_function_record_v1_system_libstdcpp_gxx_abi_'
                                  '1xxx_use_cxx11_abi_1.', 'C:'))
    return '\n'.join(out[:max_lines])


def run(quick=False):
    """
    Run the benchmark.

    Parameters
    ----------
    quick : bool
        Two rates, short segments, one round, no extra runs, no verdicts.

    Returns
    -------
    Section

    """
    start = time.perf_counter()
    rates = (1000.0, 2000.0) if quick else (
        1000.0, 1500.0, 2000.0, 2500.0, 3000.0, 4000.0, 5000.0, 6000.0)
    duration = 0.6 if quick else 2.0
    ladder = _ladder(rates, duration, 1 if quick else 2)

    rounds = len(ladder['relay'][0]['rounds'])
    table = Table(['rate (Hz)', 'node', 'handled', 'latency p50', 'latency p99',
                   'CPU node', 'of which callbacks', 'CPU sink', 'other load',
                   'missed periods'],
                  caption='Rate ladder (`reorder_window = 0`, observer timer 1 kHz), '
                          + ('two rounds shown as round 1 / round 2; ' if rounds == 2 else '')
                          + 'CPU in % of one core (median of the rounds); "of which '
                          'callbacks" is the CPU time '
                          "inside the node's own callbacks, the rest of its CPU is rclpy's "
                          'executor, take and deserialisation; "other load": cores used '
                          'meanwhile by processes outside this benchmark:')
    for i, rate in enumerate(rates):
        for kind in KINDS:
            m = ladder[kind][i]
            segs = m['rounds']
            table.add(f'{rate:g}', LABEL[kind],
                      Cell(_per_round(segs, 'handled', lambda v: f'{100 * v:.1f} %'),
                           100 * m['handled']),
                      Cell(_per_round(segs, 'p50', lambda v: f'{v * 1e6:.0f}'), m['p50']),
                      Cell(_per_round(segs, 'p99', lambda v: f'{v * 1e6:.0f}') + ' us',
                           m['p99']),
                      _pct(m['cpu'], 0), _pct(m['callbacks'], 0), _pct(m['sink_cpu'], 0),
                      Cell(f"{m['other']:.2f} cores", m['other']),
                      Cell(_per_round(segs, 'missed', lambda v: f'{100 * v:.2f} %'),
                           m['missed']) if kind != 'relay' else Cell('-'))

    summary = Table(['node', 'max sustained (samples/s), per round', "best vs relay's best",
                     'p50 at 1 kHz', 'p99 at 1 kHz', 'p99 vs relay', 'CPU per sample at 1 kHz'],
                    caption='Summary (sustained: >= 99 % handled and p99 < 20 ms; latency: '
                            'the better round; machine noise only takes throughput and adds '
                            'latency, so the best round estimates what the code can do):')
    relay_max = [_max_sustained(ladder['relay'], r) for r in range(rounds)]
    relay_p99 = ladder['relay'][0]['p99']
    ratios = {}
    for kind in KINDS:
        tops = [_max_sustained(ladder[kind], r) for r in range(rounds)]
        ratios[kind] = max(tops) / max(relay_max) if max(relay_max) else math.nan
        m = ladder[kind][0]
        per_sample = m['cpu'] / max(m['handled_rate'], 1.0)
        summary.add(LABEL[kind],
                    Cell(' / '.join(f'{t:.0f}' for t in tops), float(np.median(tops))),
                    Cell.ratio(ratios[kind]),
                    _us(m['p50']), _us(m['p99']), Cell.ratio(m['p99'] / relay_p99),
                    _us(per_sample))

    costs = callback_cost(quick)
    cost_table = Table(['callbacks per sample, in-process', 'now', 'before',
                        'before / now'],
                       caption="The node's own work per sample (`on_outputs` + `on_timer`: "
                               'validate, queue, fold in, publish estimate and innovation), '
                               'timed in this process with a subscriber to both topics '
                               'in the same process, no executor, interleaved:')
    cost_table.add('N = 40, one sample per timer tick', Cell.time(costs['now'].median),
                   Cell.time(costs['before'].median),
                   Cell.ratio(costs['before'].median / costs['now'].median))

    tables = [summary, table, cost_table]
    extra_rows = []
    profile = ''
    if not quick:
        extras = (('observer, defaults (`reorder_window` 2 ms, timer 1 kHz)', (), False),
                  ('observer, timer 2 kHz (`observer.rate` 2000, reorder 0)',
                   ('observer.reorder_window=0.0', 'observer.rate=2000.0'), False),
                  ('observer, outputs + inputs streams (reorder 0)', LADDER_PARAMS, True))
        for label, params, inputs in extras:
            timer = 2000.0 if 'observer.rate=2000.0' in params else 1000.0
            r = hotpath_run('observer', (1000.0,), 3.0, params=params, modes=MODES,
                            inputs=inputs)
            extra_rows.append((label, segment_metrics(r, r['segments'][0], exact=False,
                                                      timer_rate=timer)))
        prof_path = os.path.join(os.path.dirname(r['workdir']), 'beam_hotpath_profile.txt')
        hotpath_run('observer', (2000.0,), 3.0, params=LADDER_PARAMS, modes=MODES,
                    profile=prof_path)
        profile = _profile_text(prof_path)
        extra = Table(['configuration at 1 kHz', 'handled', 'latency p50', 'latency p99',
                       'p99 vs relay', 'CPU node', 'missed periods'],
                      caption='Latency configurations at 1 kHz (relay: p50 '
                              f"{ladder['relay'][0]['p50'] * 1e6:.0f} us, p99 "
                              f'{relay_p99 * 1e6:.0f} us, its better round in the ladder; '
                              'each configuration below is one run):')
        extra.add('observer, ladder setting (reorder 0, timer 1 kHz)',
                  _pct(ladder['observer'][0]['handled']), _us(ladder['observer'][0]['p50']),
                  _us(ladder['observer'][0]['p99']),
                  Cell.ratio(ladder['observer'][0]['p99'] / relay_p99),
                  _pct(ladder['observer'][0]['cpu'], 0),
                  _pct(ladder['observer'][0]['missed'], 2))
        for label, m in extra_rows:
            extra.add(label, _pct(m['handled']), _us(m['p50']), _us(m['p99']),
                      Cell.ratio(m['p99'] / relay_p99), _pct(m['cpu'][0], 0),
                      _pct(m['missed'], 2))
        tables.insert(2, extra)

    goals = []
    obs = ladder['observer']
    half = 0.5e-3
    if quick:
        goals.append(Goal('quick mode: no verdicts', None))
    else:
        ratio = ratios['observer']
        top = max(rates)
        goals.append(Goal(
            "throughput at least 70 % of the relay's maximum", ratio >= 0.7,
            f'highest rate sustained, best round: observer {ratio:.0%} of the relay '
            f"(before the optimisation: {ratios['legacy']:.0%}); the ladder stops at "
            f'{top:g} samples/s'))
        goals.append(Goal(
            "p99 latency at 1 kHz at most 1.5x the relay's", obs[0]['p99'] <= 1.5 * relay_p99,
            f"observer p99 {obs[0]['p99'] * 1e6:.0f} us vs relay {relay_p99 * 1e6:.0f} us "
            f"({obs[0]['p99'] / relay_p99:.2f}x), with up to one 1 ms timer period of wait "
            f"included; minus the expected half period: {(obs[0]['p99'] - half) * 1e6:.0f} us "
            f"({(obs[0]['p99'] - half) / relay_p99:.2f}x)"
            + ''.join(f"; {label}: p99 {m['p99'] * 1e6:.0f} us ({m['p99'] / relay_p99:.2f}x)"
                      for label, m in extra_rows if 'timer 2 kHz' in label)))
        goals.append(Goal('under 1 % missed timer periods at 1 kHz', obs[0]['missed'] < 0.01,
                          f"{obs[0]['missed']:.2%} of the 1 kHz periods had no tick"))
    notes = [__doc__.split('\n\n', 1)[1].strip(),
             f'Before/after in the same run: the "before" node differs from "now" only in '
             f'its callbacks and publishers (see `bench/legacy_observer_node.py`). '
             f'Callbacks alone: before/now = '
             f"{costs['before'].median / costs['now'].median:.2f}x "
             f"({costs['before'].median * 1e6:.1f} us -> {costs['now'].median * 1e6:.1f} us "
             'per sample). The CPU columns include what rclpy spends per executor wake-up, '
             'which the node cannot change beyond the number of its entities and wake-ups: '
             'the observer wakes once per sample and once per timer tick, the relay once per '
             "sample. The relay's sink receives every sample, the observer's one estimate "
             'per tick: at high rates the relay run carries more sink load on the same '
             'two cores.']
    if profile:
        notes.append('Profile of the observer node process at 2000 samples/s (pyinstrument, '
                     'library frames shown, frames above 3 % of the time):\n\n```\n'
                     + profile + '\n```')
    section = Section(NAME, TITLE, tables=tables, goals=goals, notes=notes)
    section.seconds = time.perf_counter() - start
    return section


if __name__ == '__main__':
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    print(run(quick='--quick' in sys.argv).markdown())
