"""
Replay: the observer node's estimator run offline on a bag's outputs and inputs.

`replay` runs `beam_observer.core.estimator.StreamingEstimator` with the
node's validation (`beam_observer.core.samples.read_vector`: the same
rejection reasons) on the ``outputs`` and ``inputs`` of a bag.  With
``clock='stamp'`` (the default) "now" is each sample's own stamp, the
samples taken in stamp order (a sort window of `SORT_WINDOW` of stamp
time; inputs before outputs of the same stamp); with ``clock='receive'``
"now" is the bag's receive time and the estimator is advanced on a grid of
ticks at ``observer.rate``, as the node's timer does.  A tick with nothing
queued changes nothing, so the grid skips ahead to the next message.  A
receive-time jump beyond `jump_bound` (``max(JUMP_FACTOR x`` the median
spacing, `JUMP_MIN_NS`)) that the next message confirms is a pause, counted
(``receive_time_jumps``); one that it does not (a receive time of 2^63 - 1
between ordinary ones) is skipped and rejected (``receive_time_jump``).

A regular bag is replayed in one pass (`replay_batch`, with
`StreamingEstimator.run_at_stamps`: the same result to the bit), anything
else sample by sample (`Replay`).  Details: docs/replay.md.
"""

import bisect
from collections import deque
import time

from beam_observer.core.samples import MAX_ABS, read_vector, SampleError
from beam_observer.recorded.codec import (decode_joint_states, JointStateDecoder,
                                          MalformedMessage, NS)
from beam_observer.recorded.errors import BagError
from beam_observer.recorded.reader import (check_mcap, connections_of, damaged, guard,
                                           iter_messages, mcap_files, mcap_library_messages,
                                           open_bag, uncompressed)
from beam_observer.recorded.scan import Batch, mcap_batch
import numpy as np

SORT_WINDOW = NS            # stamp order restored within 1 s of stamp time
# The one-pass replay holds the selected messages in memory: bags whose MCAP records
# are larger than this once decompressed are replayed sample by sample (streamed),
# whatever their shape.
ONE_PASS_MAX_BYTES = 2 << 30
DEFAULT_TOPICS = {'outputs': '/beam/outputs', 'inputs': '/beam/inputs',
                  'true_state': '/beam/true_state'}
#: A receive-time jump counts as one (``receive_time_jumps``) beyond
#: ``max(JUMP_FACTOR x the median spacing of the first JUMP_SPACINGS messages, JUMP_MIN_NS)``.
JUMP_FACTOR = 1000
JUMP_MIN_NS = 10 * NS
JUMP_SPACINGS = 1000
READERS = ('auto', 'mcap', 'rosbags')


class ReplayResult:
    """
    What `replay` computed and counted.

    Attributes
    ----------
    stamps, states : list
        One per estimate: its stamp (ns) and ``(xibar, etabar)`` concatenated.
    innovations, innovation_stamps : list
        ``y - C1 xibar`` before each fold, and the output's stamp.
    last_innovations : list
        Per estimate, the innovation of its last output.
    measures : list
        Per estimate ``(e_N^2, state_err^2, deflection)``, or None without a
        true state of its stamp.
    rejected : dict
        ``(topic kind, reason) -> count``; ``last_reject`` the last one's text.
    messages, outputs, inputs, truths : int
        Messages read (all, and per kind).
    bag_seconds, wall_seconds : float
        The span of receive times, and how long the replay took.
    counters : dict
        The estimator's counters at the end.
    one_pass : bool
        Whether the bag was regular enough for the one-pass path
        (`StreamingEstimator.run_at_stamps`), else replayed sample by sample.

    """

    def __init__(self, mode_names, output_names):
        self.mode_names, self.output_names = list(mode_names), list(output_names)
        self.stamps, self.states, self.measures, self.last_innovations = [], [], [], []
        self.innovations, self.innovation_stamps = [], []
        self.rejected, self.counters, self.last_reject = {}, {}, ''
        self.messages = self.outputs = self.inputs = self.truths = 0
        self.bag_seconds = self.wall_seconds = 0.0
        self.one_pass = False


class _Truth:
    """``true_state`` by stamp (a bounded window); the error measures computed in batches."""

    def __init__(self, settings, system, window=100_000, batch=4096):
        self.settings, self.system, self.window, self.batch = settings, system, window, batch
        self.n_modes = system.n_modes
        self.by_stamp = {}
        self.order = deque()
        self.m = None
        self.errors = None          # ErrorMeasures of the truth's modes (the first one)
        self._pending = []            # (index into the results, truth, state)

    def add(self, sample):
        m = len(sample.name)
        if len(sample.position) != m or len(sample.velocity) != m or m < self.n_modes:
            raise MalformedMessage(f'true_state has {len(sample.name)} names, '
                                   f'{len(sample.position)} positions and '
                                   f'{len(sample.velocity)} velocities; expected the same '
                                   f'number, at least {self.n_modes} (the modes of the '
                                   'estimate)')
        if self.m is None:
            from beam_observer.core.projection import ErrorMeasures
            self.m = m
            # the observer's own spectrum when the truth has its modes (the same beam)
            self.errors = ErrorMeasures(self.system.spectrum if m == self.n_modes
                                        else self.settings.system(m).spectrum)
        elif m != self.m:
            raise MalformedMessage(f'true_state has {m} modes, earlier ones {self.m}')
        self.by_stamp[sample.stamp_ns] = np.concatenate([sample.position, sample.velocity])
        self.order.append(sample.stamp_ns)
        while len(self.order) > self.window:
            self.by_stamp.pop(self.order.popleft(), None)

    def match(self, index, stamp, state, out):
        """Queue the estimate `index` for its measures (None stays if no truth has its stamp)."""
        truth = self.by_stamp.get(stamp)
        if truth is not None:
            self._pending.append((index, truth, state))
            if len(self._pending) >= self.batch:
                self.flush(out)

    def flush(self, out):
        """Compute the queued measures at once (the formulas of `core.projection`)."""
        if not self._pending:
            return
        idx = [p[0] for p in self._pending]
        z = np.array([p[1] for p in self._pending])
        zb = np.array([p[2] for p in self._pending])
        self._pending = []
        for i, m in zip(idx, self.measures(z, zb)):
            out[i] = m

    def measures(self, z, zb):
        """
        Return ``(e_N^2, state_err^2, deflection)`` per row (`ErrorMeasures.block`).

        `z`: truths, shape (n, 2M); `zb`: estimates, shape (n, 2N).
        """
        return list(zip(*(a.tolist() for a in self.errors.block(z, zb))))

    def match_all(self, stamps, states, truth_stamps, truths, out):
        """
        `match` and `flush` for whole arrays at once: the same blocks, so the same values.

        `stamps` (int64, increasing) and `states` (n, 2N) of the estimates,
        `truth_stamps` (int64, increasing) and `truths` ``(xi, eta)``, two
        arrays (n_t, M); every truth is in the window (the caller checked).
        """
        at = np.minimum(np.searchsorted(truth_stamps, stamps), len(truth_stamps) - 1)
        found = np.flatnonzero(truth_stamps[at] == stamps)
        for start in range(0, len(found), self.batch):
            block = found[start:start + self.batch]
            rows = at[block]
            values = self.measures(tuple(_take(t, rows) for t in truths),
                                   _take(states, block))
            first, last = int(block[0]), int(block[-1])
            if last - first + 1 == len(block):          # every estimate has its truth
                out[first:last + 1] = values
            else:
                for i, m in zip(block.tolist(), values):
                    out[i] = m


def _take(array, index):
    """``array[index]`` for int `index`: a view when it is a range (no copy)."""
    if len(index) and index[-1] - index[0] + 1 == len(index) and np.all(np.diff(index) == 1):
        return array[index[0]:index[-1] + 1]
    return array[index]


def _fits(sample, block, names):
    """Whether every message of a block passes `read_vector` (the names, length, values)."""
    return (sample.name == names and block.shape[1] == len(names)
            and bool(np.all(np.abs(block) <= MAX_ABS)))


def replay_batch(batch, est, res, out_names, in_names, tracker, progress=None):
    """
    Replay a regular bag at once (`StreamingEstimator.run_at_stamps`); False: not regular.

    Regular: every message of a kind has one layout and passes the node's
    validation, the receive order is stamp order within `SORT_WINDOW` (so
    the sort buffer of `replay` gives full stamp order), the true states
    have distinct stamps, and the estimator takes the run (its conditions).
    Then the result is the per-sample loop's, bit for bit; otherwise nothing
    is changed and the caller replays sample by sample (which counts what
    is irregular).
    """
    decoded = {k: decode_joint_states(batch.rows[k]) for k, at in batch.order.items()
               if len(at)}
    if 'outputs' not in decoded or any(d is None for d in decoded.values()):
        return False
    o_stamps, o_sample, o_blocks = decoded['outputs']
    if not _fits(o_sample, o_blocks[0], out_names):
        return False
    empty = (np.zeros(0, dtype=np.int64), None, (None, None, np.zeros((0, len(in_names)))))
    i_stamps, i_sample, i_blocks = decoded.get('inputs', empty)
    if i_sample is not None and not _fits(i_sample, i_blocks[2], in_names):
        return False
    # stamp order within the sort window, in receive order (all kinds)
    stamps = np.empty(batch.count, dtype=np.int64)
    for k, (st, _, _) in decoded.items():
        stamps[batch.order[k]] = st
    if len(stamps) > 1 and np.any(
            stamps[1:] < np.maximum.accumulate(stamps)[:-1] - SORT_WINDOW):
        return False
    t_stamps = None
    if 'true_state' in decoded:
        t_stamps, t_sample, (t_pos, t_vel, _) = decoded['true_state']
        t_sort = np.argsort(t_stamps, kind='stable')
        t_stamps = t_stamps[t_sort]
        if np.any(np.diff(t_stamps) <= 0):
            return False
        try:
            tracker.add(t_sample)          # the node-side checks of true_state, once
        except MalformedMessage:
            return False
    o_sort = np.argsort(o_stamps, kind='stable')
    i_sort = np.argsort(i_stamps, kind='stable')
    out_s = o_stamps[o_sort]
    if t_stamps is not None:
        # a true state stays in the window (`_Truth`) until its output is folded in
        rw = est.reorder_window_ns
        arrived = np.searchsorted(t_stamps, out_s + rw, 'left' if rw else 'right')
        if np.any(arrived - np.searchsorted(t_stamps, out_s, 'left') >= tracker.window):
            return False
    run = est.run_at_stamps(out_s, o_blocks[0][o_sort], i_stamps[i_sort],
                            i_blocks[2][i_sort],
                            None if progress is None else lambda f: progress(0.2 + 0.8 * f))
    if run is None:
        return False
    res.messages = batch.count
    res.outputs, res.inputs = len(o_stamps), len(i_stamps)
    res.truths = 0 if t_stamps is None else len(t_stamps)
    stamp_list = run.stamps.tolist()
    res.stamps, res.states = stamp_list, list(run.states)
    res.innovation_stamps, res.innovations = list(stamp_list), run.innovations
    res.last_innovations = list(run.innovations)
    res.measures = [None] * len(stamp_list)
    if t_stamps is not None:
        tracker.match_all(run.stamps, run.states, t_stamps,
                          (_take(t_pos, t_sort), _take(t_vel, t_sort)), res.measures)
    return True


def library_batch(files, kind_of, total, progress=None):
    """
    `beam_observer.recorded.scan.mcap_batch` through the mcap library: a `Batch`.

    The messages of `kind_of`'s topics in file order, read one by one by the
    library (``iter_messages``) and stacked by kind: the reading a one-pass
    replay with ``reader='mcap'`` makes (bench/bench_replay.py compares it
    with the scan).  Call `check_mcap` on `files` first.
    """
    from mcap.reader import NonSeekingReader
    kinds = sorted(set(kind_of.values()))
    raws = {k: [] for k in kinds}
    codes, first, last = [], None, None
    index = {k: i for i, k in enumerate(kinds)}
    for path in files:
        with open(path, 'rb') as fh:
            reader = NonSeekingReader(fh, validate_crcs=True)
            for _, channel, message in guard(reader.iter_messages(
                    topics=list(kind_of), log_time_order=False), path):
                kind = kind_of[channel.topic]
                raws[kind].append(message.data)
                codes.append(index[kind])
                first = message.log_time if first is None else first
                last = message.log_time
        if progress is not None:
            progress(min(1.0, len(codes) / total))
    rows = {}
    for kind, block in raws.items():
        size = len(block[0]) if block else 0
        rows[kind] = (np.frombuffer(b''.join(block), dtype=np.uint8).reshape(len(block), size)
                      if block and all(len(r) == size for r in block) else None)
    codes = np.array(codes, dtype=np.int8)
    return Batch(rows, {k: np.flatnonzero(codes == i) for k, i in index.items()},
                 len(codes), first, last)


class ReceiveTimeJump(ValueError):
    """A message whose receive time jumped beyond `jump_bound` and did not come back."""

    reason = 'receive_time_jump'

    def __init__(self, receive_ns, last_ns, bound_ns):
        self.detail = (f'received at {receive_ns / NS:.9g} s, {abs(receive_ns - last_ns) / NS:.3g}'
                       f' s from the message before it (bound {bound_ns / NS:g} s) and not '
                       'followed by messages near it: skipped')
        super().__init__(self.detail)


def jump_bound(receive_ns):
    """
    Return the receive-time jump (ns) beyond which `Replay` counts a jump.

    ``max(JUMP_FACTOR x median spacing, JUMP_MIN_NS)`` of the receive times
    `receive_ns` (the first `JUMP_SPACINGS` + 1 messages of the bag).
    """
    gaps = np.diff(np.asarray(receive_ns, dtype=np.float64))
    gaps = gaps[gaps > 0]
    median = float(np.median(gaps)) if len(gaps) else 0.0
    return max(JUMP_FACTOR * median, JUMP_MIN_NS)


class Replay:
    """
    The per-sample replay: samples in, the node's estimator stepped, `ReplayResult` out.

    `add` takes each message in the bag's order (``receive_ns`` and the
    decoded sample, or the `MalformedMessage` it raised), `finish` folds in
    what is left.  With ``clock='stamp'`` a bounded sort buffer restores
    stamp order (inputs first at one stamp) and each output is folded in
    when the stream has passed its stamp plus the reorder window; with
    ``'receive'`` the estimator is advanced on the tick grid of the node's
    timer up to each receive time.
    """

    def __init__(self, est, res, clock, tracker, out_names, in_names, tick_ns):
        self.est, self.res, self.clock, self.tracker = est, res, clock, tracker
        self.out_names, self.in_names = out_names, in_names
        self.tick_ns = tick_ns
        self.reorder = est.reorder_window_ns
        self.buf, self.seq, self.newest = deque(), 0, -1
        self.queued = deque()            # stamps of outputs queued in the estimator
        self.next_tick = None
        self.first = self.last = None
        self.early = []                  # receive times of the first messages (`jump_bound`)
        self.bound = None
        self.jumps = 0
        self.held = None                 # a message whose receive time jumped (`add`)

    # -- results -------------------------------------------------------------
    def reject(self, kind, err):
        """Count a message that the node would refuse, in `ReplayResult.rejected`."""
        key = (kind, err.reason)
        self.res.rejected[key] = self.res.rejected.get(key, 0) + 1
        self.res.last_reject = f'{kind}: {err.reason}: {getattr(err, "detail", err)}'

    def record(self, done):
        """Append the estimate after the outputs `done` folded in, as the node publishes it."""
        if not done:
            return
        res, est = self.res, self.est
        for stamp, innovation in done:
            res.innovation_stamps.append(stamp)
            res.innovations.append(innovation)
        res.last_innovations.append(done[-1][1])
        stamp = est.time_ns
        # estimate(), as the node publishes it: reading .xi would settle the pending
        # correction and break the fused step the node runs (round-off apart)
        state = np.concatenate(est.observer.estimate())
        res.stamps.append(stamp)
        res.states.append(state)
        res.measures.append(None)
        if self.tracker is not None:
            self.tracker.match(len(res.measures) - 1, stamp, state, res.measures)

    # -- one sample ----------------------------------------------------------
    def handle(self, kind, sample, now):
        """Validate and queue one sample at clock time `now` (the node's callbacks)."""
        from beam_observer.core.estimator import SampleRejected
        res, est = self.res, self.est
        try:
            if kind == 'outputs':
                res.outputs += 1
                est.add_output(sample.stamp_ns, read_vector(sample, 'position',
                                                            self.out_names), now)
                if self.clock == 'stamp':
                    self.queued.append(sample.stamp_ns)
            elif kind == 'inputs':
                res.inputs += 1
                est.add_input(sample.stamp_ns, read_vector(sample, 'effort', self.in_names),
                              now)
            else:
                res.truths += 1
                self.tracker.add(sample)
        except (SampleError, SampleRejected, MalformedMessage) as err:
            self.reject(kind, err)

    def release(self, stamp):
        """Fold in, one at a time, every queued output due before `stamp`."""
        queued, reorder = self.queued, self.reorder
        while queued and queued[0] + reorder <= stamp:
            self.record(self.est.advance(queued.popleft() + reorder))

    def add(self, kind, receive_ns, sample):
        """
        Take one message of the bag (`sample` decoded, or its `MalformedMessage`).

        With ``clock='receive'``, a message whose receive time jumps from the
        last one's by more than the bound (`jump_bound`) is held until the
        next message tells: if the next one is within the bound of it, the
        bag's clock moved on (a pause: counted in ``receive_time_jumps`` and
        taken); if not, it is an outlier, skipped and counted as rejected
        (``receive_time_jump``), as is a jump at the end of the bag.
        """
        self.res.messages += 1
        if self.clock != 'receive':
            self.take(kind, receive_ns, sample)
            return
        bound = self.bound or JUMP_MIN_NS
        held = self.held
        if held is not None:
            self.held = None
            if abs(receive_ns - held[1]) <= bound:
                self.jumps += 1
                if held[1] < self.last:            # the clock went back: so does the grid
                    self.next_tick = held[1]
                self.take(*held)
            else:
                self.skip(held)
        if self.last is not None and abs(receive_ns - self.last) > bound:
            self.held = (kind, receive_ns, sample)
        else:
            self.take(kind, receive_ns, sample)

    def skip(self, held):
        """Count a held message whose receive time jumped and did not come back as rejected."""
        kind, receive_ns, _ = held
        self.reject(kind, ReceiveTimeJump(receive_ns, self.last, self.bound or JUMP_MIN_NS))

    def take(self, kind, receive_ns, sample):
        """Step the estimator with one message at its receive time (`add`)."""
        if self.first is None:
            self.first = receive_ns
        elif self.bound is None and len(self.early) <= JUMP_SPACINGS:
            self.early.append(receive_ns)
        self.last = receive_ns
        if len(self.early) > JUMP_SPACINGS and self.bound is None:
            self.bound = jump_bound([self.first, *self.early])
        if isinstance(sample, MalformedMessage):
            self.reject(kind, sample)
        elif self.clock == 'receive':
            self.tick_to(receive_ns)
            self.handle(kind, sample, receive_ns)
        else:
            self.sort_in(kind, sample)

    def tick_to(self, receive_ns):
        """Run the node's timer ticks up to `receive_ns`; idle ticks skipped at once."""
        if self.next_tick is None:
            self.next_tick = receive_ns
        tick, est = self.tick_ns, self.est
        while self.next_tick <= receive_ns:
            if not est.pending:
                # nothing queued: a tick changes nothing (`StreamingEstimator.advance`),
                # so go to the last tick of the grid at or before `receive_ns`
                self.next_tick += (receive_ns - self.next_tick) // tick * tick
            self.record(est.advance(self.next_tick))
            self.next_tick += tick

    def sort_in(self, kind, sample):
        """Put a sample into the stamp-order buffer; handle what left the sort window."""
        stamp = sample.stamp_ns
        self.seq += 1
        item = (stamp, 1 if kind == 'outputs' else 0, self.seq, kind, sample)
        buf = self.buf
        if not buf or item > buf[-1]:
            buf.append(item)           # in stamp order already: the usual case
        else:
            bisect.insort(buf, item)    # out of order: sorted in (rare)
        self.newest = max(self.newest, stamp)
        while buf[0][0] < self.newest - SORT_WINDOW:
            t, _, _, k, s = buf.popleft()
            if self.queued and self.queued[0] + self.reorder <= t:
                self.release(t)
            self.handle(k, s, t)
            if not self.reorder:
                self.release(t)

    def finish(self):
        """Fold in what is still queued, then advance past every wait."""
        if self.held is not None:         # a jump at the end: nothing after it to confirm it
            self.skip(self.held)
            self.held = None
        est, queued, reorder = self.est, self.queued, self.reorder
        while self.buf:
            t, _, _, k, s = self.buf.popleft()
            self.release(t)
            self.handle(k, s, t)
            self.release(t)
        end = (max([est.time_ns or 0, *(queued or [0])]) if self.clock == 'stamp'
               else (self.next_tick or 0))
        flush = end + reorder + est.input_wait_ns + est.max_future_ns + NS
        while queued:
            self.record(est.advance(queued.popleft() + reorder))
        self.record(est.advance(flush))
        if self.tracker is not None:
            self.tracker.flush(self.res.measures)


def _decoded(stream, kind_of):
    """Yield ``(kind, receive_ns, sample or MalformedMessage)`` of ``(topic, receive_ns, raw)``."""
    decoders = {k: JointStateDecoder() for k in set(kind_of.values())}
    for topic, t, raw in stream:
        kind = kind_of[topic]
        try:
            sample = decoders[kind](raw)
        except MalformedMessage as err:
            sample = err
        yield kind, t, sample


def _build(settings):
    """Return the system and the estimator, built exactly as the observer node builds them."""
    from beam_observer.config.settings import OBSERVER_ARGUMENTS
    from beam_observer.core.errors import translated
    from beam_observer.core.estimator import make_observer, StreamingEstimator
    system, _ = settings.checked_system(dt=1.0 / settings['observer.rate'])
    with translated(OBSERVER_ARGUMENTS):                 # the core's names as keys
        est = StreamingEstimator.from_settings(make_observer(system, settings), settings)
    return system, est


def replay(bag, settings, topics=None, clock='stamp', progress=None, truth=True,
           reader='auto', one_pass=True):
    """
    Run the observer node's estimator on a bag's ``outputs`` and ``inputs``.

    A file-compressed bag is decompressed first, capped, and read as any
    other (`beam_observer.recorded.reader.uncompressed`); see `_replay` for
    the parameters, the result and the errors.
    """
    with uncompressed(bag) as plain:
        return _replay(plain, settings, topics, clock, progress, truth, reader, one_pass)


def _replay(bag, settings, topics=None, clock='stamp', progress=None, truth=True,
            reader='auto', one_pass=True):
    """
    Run the observer node's estimator on a bag's ``outputs`` and ``inputs``.

    Parameters
    ----------
    bag : str
        A rosbag2 directory or ``.mcap`` file.
    settings : Settings
        The node's parameters (``modes``, ``observer.*``, ``beam.*``).
    topics : dict, optional
        ``{'outputs': ..., 'inputs': ..., 'true_state': ...}`` (`DEFAULT_TOPICS`).
    clock : {'stamp', 'receive'}
        What "now" is for the estimator (see the module docstring).
    progress : callable, optional
        ``progress(fraction)``.
    truth : bool
        Read ``true_state`` (if the bag has it) and compute the error measures.
    reader : {'auto', 'mcap', 'rosbags'}
        How MCAP files are read: ``auto``, the one-pass scan
        (`beam_observer.recorded.scan.mcap_batch`) for a regular bag and the
        mcap library sample by sample; ``mcap``, the mcap library for both;
        ``rosbags``, rosbags sample by sample (always so for sqlite3
        bags; a file-compressed bag is decompressed first, `uncompressed`).
        Every MCAP file is checked first
        (`beam_observer.recorded.reader.check_mcap`), whatever the reader.
    one_pass : bool
        With ``clock='stamp'`` and MCAP files, replay a regular bag in one
        pass (`StreamingEstimator.run_at_stamps`: the same result, bit for
        bit, see `ReplayResult.one_pass`), if its MCAP records hold at most
        `ONE_PASS_MAX_BYTES` decompressed (they are read into memory); False: always
        sample by sample.

    Returns
    -------
    ReplayResult
        One estimate per output folded in (``stamp``) or, with ``receive``,
        one per tick that folded outputs in (what the node publishes).

    Raises
    ------
    BagError
        The bag or a topic cannot be used, or the bag is damaged or hostile
        (nothing computed).

    """
    if clock not in ('stamp', 'receive'):
        raise BagError(f'--clock {clock}: expected stamp or receive')
    if reader not in READERS:
        raise BagError(f'reader {reader}: expected one of {", ".join(READERS)}')
    names = {**DEFAULT_TOPICS, **(topics or {})}
    if len(set(names.values())) < len(names):
        raise BagError(f'topics {names}: outputs, inputs and true_state must be different')
    system, est = _build(settings)
    out_names, in_names = list(system.output_names), list(system.input_names)
    res = ReplayResult(list(system.mode_names), out_names)
    t_start = time.perf_counter()
    files = mcap_files(bag)
    held = None
    if files is not None:
        held = check_mcap(files)         # before rosbags or the mcap library read them
    with open_bag(bag, checked=True) as bag_reader:
        conns = {'outputs': connections_of(bag_reader, names['outputs']),
                 'inputs': connections_of(bag_reader, names['inputs'], required=False),
                 'true_state': (connections_of(bag_reader, names['true_state'],
                                               required=False) if truth else [])}
        total = sum(c.msgcount for cs in conns.values() for c in cs) or 1
        tracker = _Truth(settings, system) if conns['true_state'] else None
        kind_of = {c.topic: k for k, cs in conns.items() for c in cs}
        if reader == 'rosbags':
            files = None
        run = Replay(est, res, clock, tracker, out_names, in_names,
                     int(round(NS / settings['observer.rate'])))
        if files is not None and clock == 'stamp' and one_pass \
                and held <= ONE_PASS_MAX_BYTES:
            # progress: reading the first fifth, folding in the rest
            read = mcap_batch if reader == 'auto' else library_batch
            try:
                batch = read(files, kind_of, total,
                             None if progress is None else lambda f: progress(0.2 * f))
            except Exception as err:
                raise damaged(bag, err) from None
            res.one_pass = replay_batch(batch, est, res, out_names, in_names, tracker,
                                        progress)
            if res.one_pass:
                run.first, run.last = batch.first, batch.last
        if not res.one_pass:             # irregular, or not one pass: sample by sample
            if files is not None:
                stream = ((kind_of[t], r, s)
                          for t, r, s in mcap_library_messages(files, kind_of))
            else:
                selected = [c for cs in conns.values() for c in cs]
                stream = _decoded(((c.topic, t, raw) for c, t, raw in
                                   iter_messages(bag_reader, selected, bag)), kind_of)
            every = max(1, total // 50)
            for kind, receive_ns, sample in stream:
                run.add(kind, receive_ns, sample)
                if progress is not None and res.messages % every == 0:
                    progress(res.messages / total)
            run.finish()
    res.bag_seconds = 0.0 if run.first is None else (run.last - run.first) / NS
    res.wall_seconds = time.perf_counter() - t_start
    res.counters = {'processed': est.processed, 'input_gaps': est.input_gaps,
                    'duplicates_skipped': est.skipped_duplicates,
                    'open_loop_inputs': est.open_loop_inputs,
                    'nonfinite_resets': est.nonfinite_resets,
                    'outputs_dropped': est.dropped['outputs'],
                    'inputs_dropped': est.dropped['inputs'],
                    'receive_time_jumps': run.jumps}
    return res


def rejection_line(res):
    """One line: the rejection counters, as the node reports them in /diagnostics."""
    total = sum(res.rejected.values())
    parts = [f'{t}.{r} {n}' for (t, r), n in sorted(res.rejected.items())]
    extra = [f'{k} {v}' for k, v in res.counters.items() if v and k != 'processed']
    return (f'{total} messages rejected' + (f' ({", ".join(parts)})' if parts else '')
            + (f'; {", ".join(extra)}' if extra else '')
            + (f'; last: {res.last_reject}' if total else ''))
