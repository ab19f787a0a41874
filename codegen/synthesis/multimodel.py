"""Designs against the vertices of the ``[robust]`` box, and the common-Lyapunov certificate.

Two pieces (docs/design-notes.md#robust-design says what each guarantees):

* :func:`solve_multimodel`: the LMIs of one mode written for the plant of every vertex with the
  *same* variables (X, Y, Ah, Bh, Ch, Dh). With a vertex-dependent A (and B2: phi scales the
  applied force), the controller implied by common variables is the same at every vertex only if
  A and B2 were vertex-independent, so this is a *convex heuristic*: the controller is recovered
  from the nominal plant, and nothing is claimed from the synthesis LMIs at the other vertices.
* :func:`certificate`: for the fixed recovered controller, a common matrix W > 0 with
  A_v W + W A_v' + B B' < 0 at every vertex v and the energy-to-peak corners c W c' <= t. The
  closed-loop matrices are multi-affine in (1/ms, 1/mu, ks, cs, ku, phi / phi_nominal), so every
  point of the box is a convex combination of the vertices with the same weights in every entry:
  W proves quadratic stability over the whole box and, for any fixed point of the box,
  |z4_i(t)| <= sqrt(rho c_i W c_i') for every road with int(w^2 dt) <= rho. The tyre-load row
  c = ku / ((ms + mu) g) is not multi-affine but monotone in each parameter, so its maximum over
  the box is at a vertex, where it is imposed. The motor's R and L enter only the current loop,
  which this continuous model idealises: they are sampled (codegen/robust.py), not certified.
"""

from __future__ import annotations

import math
import time
import warnings

import cvxpy as cp
import numpy as np

from ..params import Params
from .lmi import _OK, LmiSolution, ScaledPlant, _Problem, scale_plant, scaling_for


def vertex_plants(params: Params, scheme: str) -> list:
    """The distinct generalized plants at the vertices of ``params.robust`` (force scaled by
    phi / phi_nominal); vertices that differ only in parameters the continuous plant does not
    contain (R, L of the current loop) give one plant."""
    from .. import robust as R
    out, seen = [], set()
    for v in R.vertices(params):
        p = R.plant_at(params, R.at_point(params, v), scheme)
        key = b"".join(np.ascontiguousarray(getattr(p, m)).tobytes() for m in ("A", "B2", "C1", "D12", "C2", "D22"))
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out


def solve_multimodel(params: Params, scheme: str, *, mode: str, rho: float) -> tuple[LmiSolution | None, str, ScaledPlant]:
    """Minimise gamma with the LMIs of ``mode`` imposed at the nominal plant and every vertex.

    Returns (solution or None, solver status, the nominal scaled plant to recover from).
    """
    from ..plant import plant
    ds = params.design
    s = scaling_for(params)          # one scaling for all vertices: the variables mean the same
    sp0 = scale_plant(plant(params, scheme), s)
    sps = [sp0] + [scale_plant(p, s) for p in vertex_plants(params, scheme)]
    if mode not in ("paper", "rigorous", "hinf"):
        from ..errors import ConfigError
        raise ConfigError("--mode", mode, "allowed with --robust: paper, rigorous, hinf")
    pb = _Problem(sp0, ds.lmi_margin)
    g2 = cp.Variable(name="gamma2", nonneg=True)
    pb.coupling()
    for sp in sps:
        q = _Problem(sp, ds.lmi_margin)
        q.X, q.Y, q.Ah, q.Bh, q.Ch, q.Dh = pb.X, pb.Y, pb.Ah, pb.Bh, pb.Ch, pb.Dh
        q.performance(mode, g2, rho=rho, peak_form=ds.peak_form)
        q.region(ds.pole_region)
        pb.psd.extend(q.psd)
    status, dt = pb.solve(g2 + ds.tie_break * pb.regularizer(), ds.solver)
    if status not in _OK:
        return None, status, sp0
    return pb.solution(status, ds.solver, dt, gamma=math.sqrt(float(g2.value)), t=None), status, sp0


def certificate(params: Params, scheme: str, controller, *, solver: str = "clarabel",
                margin: float = 1e-9) -> dict:
    """Common-Lyapunov (Gramian bound) certificate of a fixed controller over the box.

    Returns {"quadratically_stable": bool, "rho_max": largest road energy (m^2/s) with every
    energy-to-peak bound <= 1 at every point of the box (0 if none), "status", "solve_time_s",
    "vertices": count}. Computed in the LMI scaling (states by hmax, static deflection).
    """
    from .verify import closed_loop
    plants = vertex_plants(params, scheme)
    s = scaling_for(params)
    nk = controller.A.shape[0]
    T = np.diag(np.concatenate([np.diag(s.Tx), np.ones(nk)]))
    Ti = np.linalg.inv(T)
    n = T.shape[0]
    W = cp.Variable((n, n), symmetric=True)
    t = cp.Variable(nonneg=True)
    cons = [W >> margin * np.eye(n)]
    for p in plants:
        cl = closed_loop(p, controller)
        A, B, C4 = Ti @ cl.A @ T, Ti @ cl.B, cl.C4 @ T
        M = cp.bmat([[A @ W + W @ A.T, B], [B.T, -np.eye(1)]])
        cons.append(-(M + M.T) / 2 >> margin * np.eye(n + 1))
        for i in range(C4.shape[0]):
            c = C4[i:i + 1, :]
            cons.append(c @ W @ c.T <= t)
    prob = cp.Problem(cp.Minimize(t + 1e-6 * cp.trace(W)), cons)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            prob.solve(solver=cp.CLARABEL if solver == "clarabel" else cp.SCS)
        except cp.error.SolverError as exc:
            return {"quadratically_stable": False, "rho_max": 0.0, "status": f"solver_error: {exc}".splitlines()[0],
                    "solve_time_s": time.perf_counter() - t0, "vertices": len(plants)}
    ok = str(prob.status) in _OK
    if ok:  # check the returned point itself, not the solver's word
        Wv = (W.value + W.value.T) / 2
        for p in plants:
            cl = closed_loop(p, controller)
            A, B = Ti @ cl.A @ T, Ti @ cl.B
            L = A @ Wv + Wv @ A.T + B @ B.T
            if np.linalg.eigvalsh((L + L.T) / 2).max() >= 0 or np.linalg.eigvalsh(Wv).min() <= 0:
                ok = False
    tv = float(t.value) if ok else math.inf
    return {"quadratically_stable": ok, "rho_max": (1.0 / tv) if ok and tv > 0 else 0.0,
            "status": str(prob.status), "solve_time_s": time.perf_counter() - t0, "vertices": len(plants)}


def synthesize_robust(params: Params, scheme: str, mode: str | None = None):
    """:func:`codegen.synthesis.synthesize` against the vertices of ``params.robust``.

    The recovered controller is verified at the nominal plant like any design (stability,
    H-infinity norm <= gamma, rigorous peaks), then certified over the box (:func:`certificate`);
    the certificate's outcome and rho_max are in ``design.solver["robust_certificate"]`` and the
    notes. Sampled checks at every vertex and grid point: :func:`codegen.robust.evaluate`.

    Raises InfeasibleDesign when the multi-model LMIs have no solution.
    """

    from ..current_loop import design_current_loop
    from ..errors import InfeasibleDesign
    from ..plant import plant
    from .design import MODE_GUARANTEES, Design, _solver_info, _verified
    from .recover import recover
    from .. import params as P
    from .. import robust as R
    mode = mode or params.design.mode
    rho = params.rho
    user_params = params
    phi_hi = R.box(params).get("phi", ("motor", params.motor.phi, params.motor.phi))[2]
    tighten = params.motor.phi / phi_hi
    if tighten < 1.0:
        # the controller commands i_ref = u / phi_nominal, clamped at i_max: with phi up to phi_hi the
        # applied force reaches (phi_hi / phi_nominal) x the clamp. Designing (and clamping) for
        # umax x phi_nominal / phi_hi keeps the applied force within umax at every phi of the box.
        params = P.override(params, "limits", umax=params.limits.umax * tighten)
    sol, status, sp0 = solve_multimodel(params, scheme, mode=mode, rho=rho)
    if sol is None:
        raise InfeasibleDesign(f"{scheme} {mode} --robust: the multi-model LMIs over the {len(vertex_plants(params, scheme))} "
                               f"vertices of [robust] are infeasible (solver status {status}) at rho = {rho:.4g} m^2/s; "
                               "shrink the box or lower design.rho",
                               {"scheme": scheme, "mode": mode, "feasible": False, "rho": rho, "robust": True,
                                "solver": {"name": params.design.solver, "status": status}})
    ctrl, cond = recover(sol, sp0)
    ver = _verified(params, scheme, mode, plant(params, scheme), ctrl, rho, float(sol.gamma), cond)
    cert = certificate(user_params, scheme, ctrl, solver=params.design.solver)  # against the true limits
    cert["box_vertices"] = len(R.vertices(params))
    info = _solver_info(sol)
    info["robust_certificate"] = cert
    b = {k: [lo, hi] for k, (_, lo, hi) in params.robust.intervals(params).items() if hi > lo}
    notes = [MODE_GUARANTEES[mode],
             f"designed against the {cert['box_vertices']} vertices of [robust] {b} ({cert['vertices']} distinct plants) with common LMI variables "
             "(docs/design-notes.md#robust-design); controller recovered from the nominal plant",
             ("common-Lyapunov certificate over the box: quadratically stable; every energy-to-peak bound "
              f"<= 1 for road energy <= {cert['rho_max']:.4g} m^2/s (bump energy {params.rho_bump:.4g})")
             if cert["quadratically_stable"] else
             f"no common-Lyapunov certificate found (status {cert['status']}): stability over the box is only sampled"]
    if tighten < 1.0:
        notes.append(f"force limit for the design and the i_ref clamp: limits.umax x phi_nominal / phi_max = "
                     f"{params.limits.umax:.6g} N (phi up to {phi_hi:g} N/A), so the applied force stays within "
                     f"{user_params.limits.umax:g} N at every phi of the box; the design's parameters carry this umax")
    d = Design(params=params, scheme=scheme, mode=mode, rho=rho, gamma=float(sol.gamma), controller=ctrl,
               verification=ver, current_loop=design_current_loop(params), solver=info,
               split_condition=cond, envelope=None, notes=tuple(notes))
    return d
