"""
The sizes of a modal model, shared by the observer's `ModalSystem` and the FEM plant's system.

A module of its own so that the finite-element plant (`beam_observer.core.fem`)
shares no code with the spectral solver behind `beam_observer.core.modal`.
"""


class ModalShape:
    """The sizes of a modal model from its ``omega``, ``B1`` and ``C1`` (`ModalSystem`, FEM)."""

    @property
    def n_modes(self):
        """``N``, the number of modes."""
        return self.omega.size

    @property
    def n_outputs(self):
        """``r``."""
        return self.c1.shape[0]

    @property
    def n_inputs(self):
        """``k + 1``."""
        return self.b1.shape[1]
