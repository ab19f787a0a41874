"""In-process references of a bus run: the same generated C, with or without the bus quantisation.

The bus changes the closed loop in exactly two places: the ECU sees the sensor values after the
SuspSensor encoding, and the drive sees the current reference after the MotorCommand encoding
(:func:`codegen.canbus.frames.quantise`, the Python mirror of the C encoder). The bench link
carries doubles, so it changes nothing. :class:`QuantisedUpper` applies those two roundings around
an upper controller; a lock-step bus run of the same generated C must then reproduce
:func:`codegen.simulate.simulate` with it bit for bit, and the distance between the quantised and the
plain in-process run is the effect of the DBC scaling.
"""

from __future__ import annotations

import numpy as np

from .dbc import Network
from .frames import quantise


class QuantisedUpper:
    """Upper-controller wrapper (simulator protocol): quantise y, step, quantise i_ref."""

    def __init__(self, upper, net: Network):
        self.upper = upper
        self.ts = upper.ts
        s = net.message("SuspSensor")
        self.sig_stroke, self.sig_vel = s.signal("Stroke"), s.signal("BodyVelocity")
        self.sig_iref = net.message("MotorCommand").signal("CurrentRef")

    def reset(self) -> None:
        self.upper.reset()

    def step(self, y) -> float:
        yq = np.array([quantise(self.sig_stroke, y[0]), quantise(self.sig_vel, y[1])])
        return quantise(self.sig_iref, self.upper.step(yq))


def in_process(params, road, emission, net: Network | None = None, *, duration: float | None = None,
               substeps: int = 1):
    """``simulate`` with the emission's C loaded by :mod:`codegen.sil`; quantised when ``net`` is
    given. Returns a :class:`codegen.simulate.SimResult`."""
    from .. import sil
    from ..simulate import simulate

    lib = sil.load(emission)
    upper = lib.upper()
    # the ECU node conditions on its own i_ref limit only (no supply-saturation report: the
    # drive's MotorStatus would reach it two cycles late), so the reference does the same
    upper.report_applied = False
    if net is not None:
        upper = QuantisedUpper(upper, net)
    return simulate(params, road, upper, lib.lower(), duration=duration, substeps=substeps,
                    label="in-process SIL" + (" (bus quantisation)" if net is not None else ""))
