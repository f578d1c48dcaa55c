"""
A recording without ROS: the plant of a parameter file, run offline into a rosbag2 bag.

`synthesize` runs the plant that ``plant_node`` runs for the same settings, at
``plant.rate`` and as fast as the machine goes: the plant of
`beam_observer.core.projection.build_plant` (every ``plant.*`` key of the
model: ``plant.beam.*``, ``plant.model``, ``plant.modes``,
``plant.fem.elements``, ``plant.damping_ratio``, ``plant.initial_condition``)
with its measurement noise ``plant.noise.*`` (`plant_noise`, the node's), driven
by the generator ``plant.input.*`` clipped to ``plant.input_limits`` (no
commands: nobody sends any offline).  Per sample ``t_k = k h`` (``h =
round(1e9 / plant.rate)`` ns, plant time from 0) it takes what the node
publishes, in the node's order: the input ``u(t_k)``, the output ``y(t_k)``
(noise included) and the true state (the plant's ``(xi, eta)`` on the
observer beam's first ``plant.modes`` modes), then steps the plant with
``u`` held.

The bag is what ``beam-observer record`` writes of the live pipeline: a
rosbag2 directory (MCAP, metadata version 8), topics ``NS/inputs``,
``NS/outputs`` and ``NS/true_state`` (``sensor_msgs/msg/JointState``: the
input in ``effort``, the output in ``position``, the state's ``xi`` in
``position`` and ``eta`` in ``velocity``, the names and empty frame id of the
node's messages), each stamped ``t_k`` and received at ``t_k``; the offered
QoS is what ``record`` offers for the node's ``qos.samples`` and
``qos.inputs``.  ``replay``, ``play`` and ``identify`` read it like a
recorded bag.  Deterministic: the same settings and seed give the same
messages, bit for bit.

The writer is ``record``'s, `beam_observer.recorded.writer.BagWriter` (its
chunks close by size only here: no `BagWriter.tick`, so the file does not
depend on the wall clock), in a temporary directory moved in place on
success: a refused or failed run leaves nothing.  See docs/synthesize.md.
"""

from dataclasses import dataclass, field
import os
from pathlib import Path
import shutil
import tempfile
import time

from beam_observer.config.settings import input_limits
from beam_observer.core.errors import ParameterError
from beam_observer.core.plant import PlantDrive
from beam_observer.core.projection import build_plant
from beam_observer.recorded.codec import encode_joint_states, JOINT_STATE, NS
from beam_observer.recorded.errors import BagError
from beam_observer.recorded.writer import BagWriter
import numpy as np

#: Samples encoded and written per block.
BLOCK = 4096
#: Most samples one call writes (about 26 GB of bag with the default 100 plant modes).
MAX_SAMPLES = 10_000_000
TOPICS = ('inputs', 'outputs', 'true_state')


@dataclass
class PlantBlock:
    """
    Consecutive samples of the plant, as the plant node publishes them.

    Attributes
    ----------
    stamps : ndarray of int64, shape (n,)
        ``t_k`` (ns of plant time).
    u : ndarray, shape (n, k + 1)
        The input applied over ``[t_k, t_k+1)`` (generator, clipped).
    y : ndarray, shape (n, r)
        The output at ``t_k``, measurement noise included.
    xi, eta : ndarray, shape (n, plant.modes)
        The true state at ``t_k`` on the observer beam's modes.

    """

    stamps: np.ndarray
    u: np.ndarray
    y: np.ndarray
    xi: np.ndarray
    eta: np.ndarray


@dataclass
class Synthesis:
    """What `synthesize` wrote: the bag, its samples, plant time and wall time."""

    path: str
    samples: int
    dt_ns: int
    seed: int
    saturated: int = 0             # samples whose generator input was clipped to the limits
    wall_seconds: float = 0.0
    topics: dict = field(default_factory=dict)

    @property
    def plant_seconds(self):
        """Plant time covered: ``samples x h``."""
        return self.samples * self.dt_ns / NS


def sample_count(settings, t_end):
    """
    Return ``(n, dt_ns)``: the samples ``t_k = k h < t_end`` at ``plant.rate`` and ``h`` (ns).

    Raises
    ------
    ParameterError
        ``--t-end`` not a finite number of seconds giving 1 .. `MAX_SAMPLES` samples.

    """
    dt_ns = int(round(NS / settings['plant.rate']))
    try:
        t_end = float(t_end)
    except (TypeError, ValueError):
        raise ParameterError('--t-end', t_end, 'seconds > 0') from None
    if not (np.isfinite(t_end) and t_end > 0):
        raise ParameterError('--t-end', t_end, 'seconds > 0')
    n = int(round(t_end * NS / dt_ns))
    if not 1 <= n <= MAX_SAMPLES:
        raise ParameterError('--t-end', t_end, f'1 .. {MAX_SAMPLES} samples at plant.rate = '
                             f'{settings["plant.rate"]:g} Hz')
    return n, dt_ns


def check_seed(seed):
    """Return `seed` as an int in ``0 .. 2**32 - 1`` (``plant.noise.seed``'s range) or refuse."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) \
            or not 0 <= seed < 2 ** 32:
        raise ParameterError('--seed', seed, 'an integer 0 .. 4294967295')
    return int(seed)


class PlantRun:
    """
    The plant node's samples for `settings`, offline: `blocks` yields them.

    Parameters
    ----------
    settings : Settings
        Every ``plant.*`` key and the observer's ``beam.*``, ``output_model``.
    t_end : float
        Plant time (s): the samples ``t_k = k h < t_end`` (`sample_count`).
    seed : int, optional
        The noise seed instead of ``plant.noise.seed``.

    Attributes
    ----------
    samples, dt_ns : int
        From `sample_count`.
    seed : int
        The noise seed used.
    input_names, output_names, mode_names : list of str
        The names of the node's ``inputs``, ``outputs`` and ``true_state``.
    drive : beam_observer.core.plant.PlantDrive
        ``plant.input.*`` clipped to ``plant.input_limits``.

    Raises
    ------
    ParameterError
        From the settings (naming the parameter), `sample_count` or `check_seed`.

    """

    def __init__(self, settings, t_end, seed=None):
        self.samples, self.dt_ns = sample_count(settings, t_end)
        seed = check_seed(seed)
        self.seed = settings['plant.noise.seed'] if seed is None else seed
        self.setup = build_plant(settings, self.dt_ns / NS, settings['plant.initial_condition'],
                                 noise=True, seed=self.seed)
        system = self.setup.plant.system
        self.input_names, self.output_names = list(system.input_names), \
            list(system.output_names)
        self.mode_names = list(self.setup.observer_system.mode_names)
        self.drive = PlantDrive([settings.input_signal()], len(self.input_names),
                                input_limits(settings))

    @property
    def saturated(self):
        """Count the samples so far whose input was clipped to ``plant.input_limits``."""
        return self.drive.saturated

    def blocks(self, block=BLOCK, progress=None):
        """
        Yield the samples as `PlantBlock` s of up to `block` samples, from ``t_0``.

        `progress` (optional) is called with the fraction done after each block.
        """
        plant, projection = self.setup.plant, self.setup.projection
        n, n_true = self.samples, len(self.mode_names)
        n_in, n_out = len(self.input_names), len(self.output_names)
        drive = self.drive
        for start in range(0, n, block):
            m = min(block, n - start)
            u, y = np.empty((m, n_in)), np.empty((m, n_out))
            xi, eta = np.empty((m, n_true)), np.empty((m, n_true))
            for i in range(m):
                # plant_node._sample: input at t_k (clipped), output, true state, the step
                uk = drive(plant.time)
                u[i] = uk
                y[i] = plant.output()
                if projection.matched:
                    xi[i], eta[i] = plant.xi, plant.eta
                else:
                    z = projection(plant.state)
                    xi[i], eta[i] = z[:n_true], z[n_true:]
                plant.step(uk)
            yield PlantBlock((start + np.arange(m, dtype=np.int64)) * self.dt_ns, u, y, xi, eta)
            if progress is not None:
                progress((start + m) / n)


def synthesize(settings, t_end, path, seed=None, namespace='/beam', progress=None):
    """
    Run the plant of `settings` for `t_end` s of plant time and write it as a rosbag2 bag.

    Parameters
    ----------
    settings : Settings
        The parameter file's settings (every ``plant.*`` key; see the module docstring).
    t_end : float
        Plant time (s).
    path : str
        The bag directory to create (``<name>/<name>.mcap``, ``metadata.yaml``);
        it must not exist.
    seed : int, optional
        The noise seed (``plant.noise.seed`` by default).
    namespace : str
        Of the topics (``/beam``: ``/beam/inputs`` ...).
    progress : callable, optional
        ``progress(fraction)``.

    Returns
    -------
    Synthesis

    Raises
    ------
    ParameterError
        A setting, `t_end` or `seed` refused (nothing written).
    BagError
        `path` exists already.

    """
    t0 = time.perf_counter()
    run = PlantRun(settings, t_end, seed)          # every refusal before anything is created
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    target = Path(path)
    if target.exists():
        raise BagError(f'{path} exists already: not overwriting it')
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f'.{target.name}.', dir=target.parent))
    try:
        writer = BagWriter(tmp / target.name)
        samples_reliable = settings['qos.samples'] == 'reliable'
        reliable = {'inputs': settings['qos.inputs'] == 'reliable',
                    'outputs': samples_reliable, 'true_state': samples_reliable}
        conns = {t: writer.add_connection(f'{ns}/{t}', JOINT_STATE, reliable[t])
                 for t in TOPICS}
        for b in run.blocks(progress=progress):
            raws = (encode_joint_states(b.stamps, run.input_names, effort=b.u),
                    encode_joint_states(b.stamps, run.output_names, position=b.y),
                    encode_joint_states(b.stamps, run.mode_names, position=b.xi,
                                        velocity=b.eta))
            for k, stamp in enumerate(b.stamps.tolist()):
                for topic, raw in zip(TOPICS, raws):
                    writer.write(conns[topic], stamp, raw[k])
        writer.close({'beam_observer.synthesize':
                      f'plant.rate {settings["plant.rate"]:g} Hz, {run.samples} samples, '
                      f'noise seed {run.seed}'})
        os.replace(tmp / target.name, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out = Synthesis(str(path), run.samples, run.dt_ns, run.seed, run.saturated)
    out.topics = {f'{ns}/{t}': run.samples for t in TOPICS}
    out.wall_seconds = time.perf_counter() - t0
    return out
