"""State-space model of the quarter car with ball-screw actuator (paper eq. 1, 2, 7).

States x = [xs - xu (stroke, m), dxs (body velocity, m/s), xu - xg (tyre deflection, m),
dxu (wheel velocity, m/s)]; disturbance w = dxg (road velocity, m/s); control u (actuator force, N,
+u on the sprung mass, -u on the unsprung mass); measurement y = [stroke, body velocity].

Performance outputs per scheme:

- S1: z = [ddxs]
- S2: z = [ddxs, dxu - dxg]
- S3: z = [ddxs, I, dxu - dxg]  (I = u / phi, A)

Constraint output z4 = [stroke / hmax, ku (xu - xg) / F_static, u / umax] (each limited to |.| <= 1).

Motor electrical model (eq. 4, 12, 13): L dI/dt = U - R I - phi v, with v = dxs - dxu.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ConfigError
from .params import Params

SCHEMES = ("S1", "S2", "S3")


@dataclass(frozen=True)
class Plant:
    """Generalized plant of eq. (7), SI units.

    Shapes: A (4, 4), B1 (4, 1), B2 (4, 1), C1 (nz, 4), D11 (nz, 1), D12 (nz, 1), C2 (3, 4),
    D21 (3, 1), D22 (3, 1), Cy (2, 4), Dy (2, 1).
    """

    scheme: str
    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    D11: np.ndarray
    D12: np.ndarray
    C2: np.ndarray
    D21: np.ndarray
    D22: np.ndarray
    Cy: np.ndarray
    Dy: np.ndarray
    z_names: tuple[str, ...]

    @property
    def n(self) -> int:
        return self.A.shape[0]


def quarter_car(params: Params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A, B1 (road velocity), B2 (force) of eq. (1)."""
    v = params.vehicle
    ms, mu, ks, cs, ku = v.ms, v.mu, v.ks, v.cs, v.ku
    A = np.array([
        [0.0, 1.0, 0.0, -1.0],
        [-ks / ms, -cs / ms, 0.0, cs / ms],
        [0.0, 0.0, 0.0, 1.0],
        [ks / mu, cs / mu, -ku / mu, -cs / mu],
    ])
    B1 = np.array([[0.0], [0.0], [-1.0], [0.0]])
    B2 = np.array([[0.0], [1.0 / ms], [0.0], [-1.0 / mu]])
    return A, B1, B2


def constraint_output(params: Params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """C2, D21, D22 of the normalised constraint output z4 (eq. 6)."""
    C2 = np.zeros((3, 4))
    C2[0, 0] = 1.0 / params.limits.hmax
    C2[1, 2] = params.vehicle.ku / params.tyre_static_load
    D21 = np.zeros((3, 1))
    D22 = np.array([[0.0], [0.0], [1.0 / params.limits.umax]])
    return C2, D21, D22


def plant(params: Params, scheme: str) -> Plant:
    """Generalized plant for scheme S1, S2 or S3."""
    if scheme not in SCHEMES:
        raise ConfigError("--scheme", scheme, "allowed one of " + ", ".join(SCHEMES))
    A, B1, B2 = quarter_car(params)
    acc_row, acc_d = A[1:2, :], B2[1:2, :]       # ddxs = A[1] x + u / ms
    tyre_vel = np.array([[0.0, 0.0, 0.0, 1.0]])  # dxu - dxg = x4 - w
    rows, d11, d12, names = [acc_row], [[0.0]], [acc_d[0]], ["body_acc"]
    if scheme == "S3":
        rows.append(np.zeros((1, 4)))
        d11.append([0.0])
        d12.append([1.0 / params.motor.phi])
        names.append("current")
    if scheme in ("S2", "S3"):
        rows.append(tyre_vel)
        d11.append([-1.0])
        d12.append([0.0])
        names.append("tyre_velocity")
    C2, D21, D22 = constraint_output(params)
    Cy = np.eye(2, 4)
    return Plant(scheme=scheme, A=A, B1=B1, B2=B2, C1=np.vstack(rows), D11=np.array(d11),
                 D12=np.array(d12).reshape(-1, 1), C2=C2, D21=D21, D22=D22, Cy=Cy,
                 Dy=np.zeros((2, 1)), z_names=tuple(names))


def voltage_output(params: Params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Cv, Dv, Ev) of the winding voltage U = Cv x + Dv u + Ev du/dt (V), u the force (N).

    U = R I + L dI/dt + phi v with I = u / phi and v = dxs - dxu (eq. 4 with an ideal current
    loop). The inductive term Ev du/dt = (L / phi) du/dt is large for the default motor (0.3 H:
    5 A at 10 Hz needs about 94 V) and is not affine in the controller variables of the LMI
    change of variables unless du/dt is made a plant input (an integrator at the plant input).
    Shapes: Cv (1, 4) in V per state unit, Dv (1, 1) in V/N, Ev (1, 1) in V s/N.
    """
    m = params.motor
    Cv = np.array([[0.0, m.phi, 0.0, -m.phi]])
    Dv = np.array([[m.resistance / m.phi]])
    Ev = np.array([[m.inductance / m.phi]])
    return Cv, Dv, Ev


def motor_model(params: Params) -> tuple[float, float, float]:
    """(a, b1, b2) of eq. (13): dI/dt = a I + b1 U + b2 v, a = -R/L, b1 = 1/L, b2 = -phi/L."""
    m = params.motor
    return -m.resistance / m.inductance, 1.0 / m.inductance, -m.phi / m.inductance
