"""
Issue 22.1, not a `run.py` row: the codec's per-message encode and decode against rclpy's.

A ``sensor_msgs/JointState`` the shape of the observer's ``estimate`` (N
names, N positions, N velocities, frame_id ``corrected``) for N in {40, 100}:

- encode: `templates.JointStateTemplate.fill` (stamp and arrays written into
  the pre-encoded buffer, bytes returned) against the typed path as the
  nodes take it now, `ros.messages.JointStateWriter.fill` (a reused message,
  arrays written through numpy views) then
  ``rclpy.serialization.serialize_message``;
- decode: `templates.JointStateReader` (name block compared as bytes,
  numpy views) on the template's bytes (padding zero: the plain compare)
  and on the same bytes with the name block's padding set to 0xaa (as
  rclpy's serialiser may leave it: the masked compare), against
  ``deserialize_message`` of rclpy's bytes plus the names check and the two
  arrays as numpy views (what `ros.messages.read_vector` starts from).

Time is the process's CPU time per call (``time.process_time``), not wall
time: the machine is shared, and CPU time is what a node pays.  The cases
alternate, one loop of about 20 ms each per round, in an order rotated each
round; medians over the rounds, and the ratios are within this run.
Prints a markdown table with the command and the load average before and
after.

    .venv/bin/python bench/bench_codec.py [--rounds 15]
"""

import argparse
import os
import statistics
import sys
import time

import beam_observer.blas  # noqa: F401  (first: one BLAS thread)
from beam_observer.recorded import cdr, templates
from beam_observer.ros.messages import JointStateWriter
import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

SIZES = (40, 100)


def cases(n):
    """Return the timed cases for N = `n`: name -> callable."""
    names = [f'xi_{k}' for k in range(1, n + 1)]
    rng = np.random.default_rng(n)
    xi, eta = rng.standard_normal(n), rng.standard_normal(n)
    writer = JointStateWriter(names, ('position', 'velocity'))
    template = templates.JointStateTemplate(names, n, n, 0, frame_id='corrected')
    stamp = [1_700_000_000_000_000_000]

    def typed_encode():
        stamp[0] += 1_000_000
        return serialize_message(writer.fill(stamp[0], xi, eta, frame_id='corrected'))

    def template_encode():
        stamp[0] += 1_000_000
        return template.fill(stamp[0], xi, eta)

    theirs = typed_encode()
    ours = template_encode()
    reader = templates.JointStateReader(names)
    block, mask = cdr.name_block(names)
    start = ours.index(block)
    dirty = bytearray(ours)
    for k in np.flatnonzero(mask == 0):
        dirty[start + k] = 0xaa
    dirty = bytes(dirty)

    def typed_decode():
        msg = deserialize_message(theirs, JointState)
        if list(msg.name) != names:
            raise AssertionError('names')
        return (np.frombuffer(msg.position, float) if len(msg.position) else None,
                np.frombuffer(msg.velocity, float) if len(msg.velocity) else None)

    def reader_decode(raw):
        def call():
            s = reader(raw)
            if s.name is not reader.names:
                raise AssertionError('took the full decode')
            return s
        return call

    masked = reader.masked
    reader_decode(dirty)()
    if reader.masked != masked + 1:
        raise AssertionError('the padded bytes did not take the masked compare')
    for call in (typed_decode, reader_decode(ours)):
        call()
    return {'encode: serialize_message': typed_encode,
            'encode: template': template_encode,
            'decode: deserialize_message': typed_decode,
            'decode: reader, padding zero': reader_decode(ours),
            'decode: reader, padding garbage': reader_decode(dirty)}


def cpu_per_call(cases, rounds, target=0.02):
    """Return name -> median CPU seconds per call over `rounds` alternating rounds."""
    names = list(cases)
    calls = {}
    for name in names:                       # calibrate: about `target` s of CPU per loop
        n, spent = 1, 0.0
        while spent < target / 4:
            n *= 2
            start = time.process_time()
            for _ in range(n):
                cases[name]()
            spent = time.process_time() - start
        calls[name] = max(1, int(n * target / spent))
    samples = {name: [] for name in names}
    for r in range(rounds):
        for name in names[r % len(names):] + names[:r % len(names)]:
            func, n = cases[name], calls[name]
            start = time.process_time()
            for _ in range(n):
                func()
            samples[name].append((time.process_time() - start) / n)
    return {name: statistics.median(v) for name, v in samples.items()}


def main(argv=None):
    """Time the cases and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--rounds', type=int, default=15)
    args = parser.parse_args(argv)
    load_before = os.getloadavg()
    rows = []
    for n in SIZES:
        rows.append((n, cpu_per_call(cases(n), args.rounds)))
    load_after = os.getloadavg()
    us = '{:.2f} us'.format
    print(f'command: `.venv/bin/python bench/bench_codec.py --rounds {args.rounds}`')
    print('load average (1, 5, 15 min): before ' + ', '.join(f'{v:.2f}' for v in load_before)
          + '; after ' + ', '.join(f'{v:.2f}' for v in load_after))
    print()
    print("CPU time per message (median over the rounds); ratio = ours / rclpy's")
    print()
    print('| N | encode: serialize_message | encode: template | ratio | '
          'decode: deserialize_message | decode: reader (padding zero) | ratio | '
          'decode: reader (padding garbage, masked) | ratio |')
    print('|---|---|---|---|---|---|---|---|---|')
    for n, t in rows:
        enc_t, enc_o = t['encode: serialize_message'], t['encode: template']
        dec_t = t['decode: deserialize_message']
        dec_o, dec_m = t['decode: reader, padding zero'], t['decode: reader, padding garbage']
        print(f'| {n} | {us(enc_t * 1e6)} | {us(enc_o * 1e6)} | {enc_o / enc_t:.3f}x | '
              f'{us(dec_t * 1e6)} | {us(dec_o * 1e6)} | {dec_o / dec_t:.3f}x | '
              f'{us(dec_m * 1e6)} | {dec_m / dec_t:.3f}x |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
