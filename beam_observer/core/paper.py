"""
The paper's constants, in one place (section ``sec_simulations``).

Every study, figure and command that reproduces the paper's experiments
takes these from here: the initial error, the gain ``gamma = 6`` of the
headline runs, the gain sets of the figures, and the mode counts ``N``.
"""

import numpy as np

# The gain of the paper's headline runs, every output.
PAPER_GAMMA = 6.0
# The gains of the paper's figures (one run each, every output).
PAPER_GAINS = (0.8, 6.0, 12.0)
# The mode counts the paper compares.
PAPER_MODES = (6, 16, 40)


def paper_initial_error(system):
    """``Delta_j(0) = delta_j(0) = 1 / (j omega_j)`` (section ``sec_simulations``)."""
    d = 1.0 / (np.arange(1, system.n_modes + 1) * system.omega)
    return np.concatenate([d, d])
