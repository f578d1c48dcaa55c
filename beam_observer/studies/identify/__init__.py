"""
Identification of the beam's parameters from recorded inputs and outputs (issue 21).

Output-error least squares on the package's exact sampled-data model: for
trial parameters the modal system of `beam_observer.core.modal.build_system`
(`FIT_MODES` modes by default) is advanced by the exact zero-order-hold
flow with modal damping ``2 zeta omega_j`` (the map of
`beam_observer.core.plant.DampedFlow`, written here as one second-order
filter per mode), the initial modal state is fitted linearly at every trial
(variable projection: it enters linearly), and the weighted residual between
the measured and modelled outputs is minimised over the logarithms of the
free parameters by `scipy.optimize.least_squares`.  Standard errors come
from the Jacobian at the solution, ``(J^T J)^-1`` times the residual
variance; a direction of the scaled Jacobian that the data do not determine
is named and left at its start value.  The data checks (`check_record`) turn
bad data into one line (`IdentifyError`).  The method, what each parameter
is identified from and what cannot be identified: ``docs/identify.md``.

The package imports the core only (no ROS, no settings): the bag reading is
the CLI's (``beam-observer identify``), the CSV reading is `read_csv`.  Its
modules, one job each: `data` (`Record`, the CSV, `IdentifyError`), `model`
(the free keys, the exact ZOH model, the free response), `fit`
(`identify`, `Identification`), `checks` (`check_record`), `report` (the
parameter file, the PNG), `recordings` (the issue's truth, `record_plant`).
"""

from beam_observer.studies.identify.checks import (BAND_LEVEL, check_record, input_band,
                                                   MIN_PERIODS, RATE_TOLERANCE)
from beam_observer.studies.identify.data import _cut, IdentifyError, read_csv, Record, write_csv
from beam_observer.studies.identify.fit import (CORRELATION_REPORT, FIRST_WINDOW,
                                                Identification, identify, MAX_LOG_ERROR,
                                                MAX_SAMPLES, RANK_TOLERANCE, SEARCH_RANGE,
                                                WINDOW_GROWTH)
from beam_observer.studies.identify.model import (_Projector, base_beam, DAMPING_START,
                                                  DEFAULT_FREE, FIT_MODES, forced_modes,
                                                  free_basis, free_poles, model_of,
                                                  simulate_outputs, start_values, UNITS)
from beam_observer.studies.identify.recordings import (chirp, record_plant, true_beam,
                                                       true_values, TRUTH_DAMPING,
                                                       TRUTH_OFFSETS)
from beam_observer.studies.identify.report import (parameter_file_text, plot_report,
                                                   write_parameter_file)

__all__ = ['BAND_LEVEL', 'base_beam', 'check_record', 'chirp', 'CORRELATION_REPORT',
           'DAMPING_START', 'DEFAULT_FREE', 'FIRST_WINDOW', 'FIT_MODES', 'forced_modes',
           'free_basis', 'free_poles', 'identify', 'Identification', 'IdentifyError',
           'input_band', 'MAX_LOG_ERROR', 'MAX_SAMPLES', 'MIN_PERIODS', 'model_of',
           'parameter_file_text', 'plot_report', 'RANK_TOLERANCE', 'RATE_TOLERANCE',
           'read_csv', 'Record', 'record_plant', 'SEARCH_RANGE', 'simulate_outputs',
           'start_values', 'true_beam', 'true_values', 'TRUTH_DAMPING', 'TRUTH_OFFSETS', 'UNITS',
           'WINDOW_GROWTH', 'write_csv', 'write_parameter_file', '_cut', '_Projector']
