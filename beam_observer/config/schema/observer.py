"""The observer node's entries (``observer.*``, ``allow_unobservable``)."""

from beam_observer.config.schema.param import FLOATS, OBSERVER, Param, PERIOD, RATE
from beam_observer.core.beam import BeamParameters
from beam_observer.core.observers import METHODS as OBSERVER_METHODS

_B = BeamParameters()

# The argument names of the observer model (`beam_observer.core.observers.build_observer`,
# `beam_observer.core.kalman`) and of the streaming estimator's rules
# (`beam_observer.core.estimator.StreamingEstimator.configure`) as parameter keys: a
# refusal is translated to the key the user set (`beam_observer.core.errors.translated`).
OBSERVER_ARGUMENTS = {
    'gains': 'observer.gains',
    'damping_ratio': 'beam.damping_ratio',
    'method': 'observer.method',
    'measurement_sigma': 'observer.kalman.measurement_sigma',
    'sigma_v': 'observer.kalman.measurement_sigma',
    'process_sigma': 'observer.kalman.process_sigma',
    'sigma_w': 'observer.kalman.process_sigma',
    **{name: f'observer.{name}' for name in (
        'reorder_window', 'max_future', 'input_wait', 'sensor_timeout', 'stale_behavior',
        'publish', 'wall_timeout', 'predict_to_current_time')},
}

SCHEMA = (
    Param('allow_unobservable', False, bool,
          'start even if some mode is seen by no output (Assumption 4 fails)',
          owners=(OBSERVER,)),
    Param('observer.method', 'sampled', str,
          "sampled: exact flow and implicit injection; zoh: the paper's observer with y held; "
          'kalman: steady-state Kalman filter', OBSERVER_METHODS, runtime=True,
          rebuilds='the model observer (the state carries over)'),
    Param('observer.rate', 1000.0, float, 'observer update rate', **RATE),
    Param('observer.gains', [6.0] * (1 + len(_B.sensor_positions)), FLOATS,
          'gains gamma_s, one per output', low=1e-6, high=1e6, runtime=True,
          rebuilds='the injection matrix (state kept)',
          why='gamma > 0 (Theorem 1), at least 1e-6 (no subnormal arithmetic in the '
              "injection); at most 1e6, far beyond the paper's 0.8 .. 12: "
              'h gamma |C1 C1^T| stays below 1e22 (default beam, N = 1000, 1 Hz), no '
              'overflow, and the injection matrix is finite and near its infinite-gain '
              'limit'),
    Param('observer.kalman.measurement_sigma', [1e-3], FLOATS,
          'kalman: measurement noise standard deviation per output, in output units '
          '(one value: all outputs)', low=1e-9, high=1e6, runtime=True,
          rebuilds='the Kalman gain (Riccati solution; the state carries over)',
          why='sigma^2 finite and normal; the Riccati solution is checked when it is built'),
    Param('observer.kalman.process_sigma', 0.1, float,
          'kalman: standard deviation of the random body force held over each sample',
          unit='N', low=1e-9, high=1e6, runtime=True,
          rebuilds='the Kalman gain (Riccati solution; the state carries over)',
          why='sigma^2 finite and normal; the Riccati solution is checked when it is built'),
    Param('observer.predict_to_current_time', False, bool,
          'publish the estimate predicted to the current time instead of the last sample time',
          runtime=True),
    Param('observer.reorder_window', 0.002, float,
          'samples wait this long before they are folded in, so late ones keep their order',
          unit='s', low=0.0, high=10.0, runtime=True),
    Param('observer.input_wait', 3.5, float,
          'an output waits this long (from arrival) for the input stream to reach its stamp, '
          'longer than a reliable repair after an outage (Fast DDS heartbeat: 3 s); 0 = never',
          unit='s', low=0.0, high=3600.0, runtime=True),
    Param('observer.max_future', 0.5, float,
          'reject samples stamped more than this far ahead of the clock', runtime=True,
          **PERIOD),
    Param('observer.sensor_timeout', 0.1, float, 'no sample for this long: stale', runtime=True,
          **PERIOD),
    Param('observer.stale_behavior', 'predict', str,
          'when stale: predict (open loop, flagged) or hold the last estimate',
          ('predict', 'hold'), runtime=True),
    Param('observer.publish', 'timer', str,
          'timer: fold in and publish at observer.rate; sample: fold in each in-order sample '
          'on arrival and publish its corrected estimate at once (the timer still drives '
          'predictions and staleness, and while samples flow in order runs as a watchdog at '
          'observer.sensor_timeout / 10, at most 0.1 s)', ('timer', 'sample'), runtime=True),
)
