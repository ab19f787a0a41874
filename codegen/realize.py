"""Realization of the discrete upper controller: the coordinates the generated C computes in.

Choice (documented in the manifest of every emission):

``modal`` (default)
    Real block-diagonal (modal) form: one 1x1 block per real pole, one 2x2 block
    ``[[sigma, omega], [-omega, sigma]]`` per complex pair ``sigma +/- j omega``. Why:

    * each block is a scaled rotation, so ``||A_b^j v|| = r_b^j ||v||`` exactly (``r_b = |z_b|``):
      rounding errors injected into a mode decay at that mode's own rate and never couple into the
      others. This is what makes the float error bound of :func:`roundoff_bound` computable and
      tight, whatever the horizon;
    * A has 2 non-zeros per state instead of nk: the C step does fewer multiply-accumulates;
    * a pole close to |z| = 1 (docs/design-notes.md#controller-poles-sampling: the recovered controllers have lightly damped poles near
      1 250 rad/s) is represented by (sigma, omega) directly, whose float rounding moves |z| by at
      most one ulp, whereas the coefficients of a direct/companion form place it ill-conditionedly.

    The remaining freedom of each block (a rotation and a scale that commute with it) is fixed
    canonically: the block's output row is rotated to ``[c, 0]`` with ``c > 0`` and the block is
    scaled so that its output gain ``c`` equals the norm of its input gains (inputs weighted by their
    plausibility ranges), i.e. each mode is input/output balanced. Blocks are ordered by |z|, then
    angle. The result is therefore unique for a given (Ad, Bd, Cd, Dd), which keeps the generated
    code byte-identical across runs.

``schur``
    Fallback when the eigenvector matrix is ill-conditioned (repeated or nearly repeated poles,
    ``cond(V) > MODAL_COND_LIMIT``): real Schur form, orthogonal transformation (cond 1).

``direct``
    The coordinates of the sampled controller as returned by the discretization (for comparison).

Conditioning is reported as ``cond(T)`` of the similarity transformation from the sampled
coordinates and as the Mullis-Roberts roundoff noise gain ``sum_i K_ii W_ii`` (K, W the
controllability and observability Gramians with the inputs scaled by their ranges; its minimum
over all realizations is ``(sum of Hankel singular values)^2 / nk``) for the chosen and the direct
realization, so the choice can be judged.

Coefficients are rounded to ``SIGNIFICANT_DIGITS`` significant digits after the transformation:
that is 1e-10 relative (far below float resolution and below the accuracy of the LMI solution),
and it makes the emitted bytes insensitive to last-bit differences of LAPACK between machines.
Everything downstream (verification, C, manifest, Python reference) uses the rounded matrices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

SIGNIFICANT_DIGITS = 10
MODAL_COND_LIMIT = 1e8
FORMS = ("modal", "schur", "direct")


@dataclass(frozen=True)
class Realization:
    """xi[k+1] = A xi[k] + B y[k], u[k] = C xi[k] + D y[k] in the emitted coordinates.

    Shapes: A (nk, nk), B (nk, 2), C (1, nk), D (1, 2); SI units (y = [stroke m, body velocity m/s],
    u = force N). ``blocks``: sizes of the diagonal blocks of A (modal/schur); ``T``: the sampled
    coordinates are ``xi_sampled = T xi``; ``cond_T``: 2-norm condition number of T;
    ``noise_gain``: Mullis-Roberts roundoff noise gain (None if A is not Schur stable);
    ``noise_gain_direct``: the same for the sampled coordinates; ``noise_gain_min``: its lower bound
    over all realizations.
    """

    form: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    T: np.ndarray
    blocks: tuple[int, ...]
    cond_T: float
    noise_gain: float | None
    noise_gain_direct: float | None
    noise_gain_min: float | None
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def nk(self) -> int:
        return self.A.shape[0]

    def conditioning(self) -> dict:
        """Numbers for the manifest."""
        return {"form": self.form, "blocks": list(self.blocks), "cond_T": _sig(self.cond_T, 6),
                "roundoff_noise_gain": _sig(self.noise_gain, 6),
                "roundoff_noise_gain_direct": _sig(self.noise_gain_direct, 6),
                "roundoff_noise_gain_min": _sig(self.noise_gain_min, 6),
                "coefficient_digits": SIGNIFICANT_DIGITS, "notes": list(self.notes)}


def _sig(x: float | None, digits: int) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return float(f"{x:.{digits - 1}e}")


def round_sig(M: np.ndarray, digits: int = SIGNIFICANT_DIGITS) -> np.ndarray:
    """Round every entry to ``digits`` significant digits (exact zeros stay zero)."""
    M = np.asarray(M, float)
    out = np.array([float(f"{v:.{digits - 1}e}") for v in M.ravel()]).reshape(M.shape)
    return out + 0.0  # no negative zeros


def noise_gain(A, B, C, input_scale) -> float | None:
    """Mullis-Roberts roundoff noise gain sum_i K_ii W_ii (None unless A is Schur stable).

    K solves K = A K A' + Bs Bs' (Bs = B diag(input_scale)), W solves W = A' W A + C' C: K_ii is the
    variance of state i for unit white range-normalised inputs, W_ii the output variance caused by
    unit white noise injected into state i.
    """
    A = np.asarray(A, float)
    if A.size == 0 or np.max(np.abs(np.linalg.eigvals(A))) >= 1:
        return None
    Bs = np.asarray(B, float) * np.asarray(input_scale, float)[None, :]
    K = sla.solve_discrete_lyapunov(A, Bs @ Bs.T)
    W = sla.solve_discrete_lyapunov(A.T, np.asarray(C, float).T @ np.asarray(C, float))
    return float(np.sum(np.diag(K) * np.diag(W)))


def _noise_gain_min(A, B, C, input_scale) -> float | None:
    A = np.asarray(A, float)
    if A.size == 0 or np.max(np.abs(np.linalg.eigvals(A))) >= 1:
        return None
    Bs = np.asarray(B, float) * np.asarray(input_scale, float)[None, :]
    K = sla.solve_discrete_lyapunov(A, Bs @ Bs.T)
    W = sla.solve_discrete_lyapunov(A.T, C.T @ C)
    hsv = np.sqrt(np.maximum(np.linalg.eigvals(K @ W).real, 0.0))
    return float(np.sum(hsv) ** 2 / A.shape[0])


def _modal_transform(A: np.ndarray, B: np.ndarray, C: np.ndarray, input_scale) -> tuple[np.ndarray, list[int], float]:
    """T (real) with T^-1 A T block diagonal, canonical per-block rotation and scale; cond(V)."""
    n = A.shape[0]
    lam, V = np.linalg.eig(A)
    cond_v = float(np.linalg.cond(V))
    scale_tol = max(1.0, float(np.max(np.abs(lam))))
    # one representative per real pole / complex pair (imag > 0)
    reps = []
    used = np.zeros(n, bool)
    for i in np.argsort(np.abs(lam) + 1e-3 * np.angle(lam)):
        if used[i]:
            continue
        used[i] = True
        if abs(lam[i].imag) <= 1e-12 * scale_tol:
            reps.append((lam[i].real, 0.0, V[:, i].real / np.linalg.norm(V[:, i].real)))
        else:
            # find its conjugate partner
            j = np.argmin(np.abs(lam - np.conj(lam[i])) + used * 1e300)
            used[j] = True
            v = V[:, i] if lam[i].imag > 0 else V[:, j]
            reps.append((lam[i].real, abs(lam[i].imag), v))
    # canonical order: |z| ascending, then angle
    reps.sort(key=lambda r: (math.hypot(r[0], r[1]), math.atan2(r[1], r[0])))
    cols, blocks = [], []
    Bs_w = np.asarray(input_scale, float)
    for sigma, omega, v in reps:
        if omega == 0.0:
            Tb = v.reshape(n, 1).astype(float)
        else:
            Tb = np.column_stack([v.real, v.imag])
        # canonical rotation (commutes with the block): output row -> [c, 0], c > 0
        cb = (C @ Tb).ravel()
        if omega != 0.0 and np.hypot(cb[0], cb[1]) > 0:
            a, b = cb / np.hypot(cb[0], cb[1])
            Tb = Tb @ np.array([[a, -b], [b, a]])
        elif omega == 0.0 and cb[0] < 0:
            Tb = -Tb
        cols.append(Tb)
        blocks.append(Tb.shape[1])
    T = np.hstack(cols)
    # per-block scaling: output gain = range-weighted input gain
    Ti = np.linalg.inv(T)
    Bn = Ti @ B * Bs_w[None, :]
    Cn = C @ T
    k = 0
    for nb in blocks:
        sl = slice(k, k + nb)
        bn = float(np.linalg.norm(Bn[sl]))
        cn = float(np.linalg.norm(Cn[:, sl]))
        if bn > 0 and cn > 0:
            T[:, sl] *= math.sqrt(bn / cn)
        k += nb
    return T, blocks, cond_v


def _exact_blocks(A_new: np.ndarray, blocks: list[int]) -> np.ndarray:
    """Zero the (rounding-level) off-block entries and put each 2x2 block in [[s, w], [-w, s]] form."""
    out = np.zeros_like(A_new)
    k = 0
    for nb in blocks:
        if nb == 1:
            out[k, k] = A_new[k, k]
        else:
            blk = A_new[k:k + 2, k:k + 2]
            s = 0.5 * (blk[0, 0] + blk[1, 1])
            w = 0.5 * (blk[0, 1] - blk[1, 0])
            out[k:k + 2, k:k + 2] = [[s, w], [-w, s]]
        k += nb
    return out


def realize(A, B, C, D, *, form: str = "modal", input_scale=(1.0, 1.0)) -> Realization:
    """Transform a discrete controller into the coordinates the C will use.

    Parameters
    ----------
    A, B, C, D : discrete controller, shapes (nk, nk), (nk, 2), (1, nk), (1, 2), SI units.
    form : "modal" (default; falls back to "schur" when the poles are (nearly) repeated),
        "schur" or "direct".
    input_scale : plausibility range of each input (m, m/s): weights of the inputs in the per-mode
        balancing and in the noise gain.

    Returns
    -------
    Realization with coefficients rounded to ``SIGNIFICANT_DIGITS`` significant digits.
    """
    A, B, C, D = (np.atleast_2d(np.asarray(m, float)) for m in (A, B, C, D))
    if form not in FORMS:
        from .errors import ConfigError
        raise ConfigError("--realization", form, "allowed one of " + ", ".join(FORMS))
    n = A.shape[0]
    notes: list[str] = []
    blocks: list[int]
    if form == "modal":
        T, blocks, cond_v = _modal_transform(A, B, C, input_scale)
        if not np.isfinite(cond_v) or cond_v > MODAL_COND_LIMIT:
            notes.append(f"modal form refused: eigenvector matrix cond {cond_v:.3g} > "
                         f"{MODAL_COND_LIMIT:g} (repeated poles); real Schur form used")
            form = "schur"
    if form == "schur":
        S, T = sla.schur(A, output="real")
        # blocks of the quasi-triangular form
        blocks, k = [], 0
        while k < n:
            if k + 1 < n and abs(S[k + 1, k]) > 1e-14 * max(1.0, np.abs(S).max()):
                blocks.append(2)
                k += 2
            else:
                blocks.append(1)
                k += 1
    if form == "direct":
        T = np.eye(n)
        blocks = [n] if n else []
    Ti = np.linalg.inv(T)
    A_new = Ti @ A @ T
    if form == "modal":
        A_new = _exact_blocks(A_new, blocks)
    elif form == "schur":
        A_new = np.triu(A_new, -1)
    B_new, C_new = Ti @ B, C @ T
    if form == "modal":  # the canonical rotation made the second output entry of each pair zero
        k = 0
        for nb in blocks:
            if nb == 2:
                C_new[0, k + 1] = 0.0
            k += nb
    A_r, B_r, C_r, D_r = (round_sig(m) for m in (A_new, B_new, C_new, D))
    cond_t = float(np.linalg.cond(T)) if n else 1.0
    return Realization(form=form, A=A_r, B=B_r, C=C_r, D=D_r, T=T, blocks=tuple(blocks),
                       cond_T=cond_t, noise_gain=noise_gain(A_r, B_r, C_r, input_scale),
                       noise_gain_direct=noise_gain(A, B, C, input_scale),
                       noise_gain_min=_noise_gain_min(A, B, C, input_scale), notes=tuple(notes))


def add_delay(A, B, C, D) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One sample of computation delay: a last state holds the force computed at the previous sample.

    u_applied[k] = u[k-1]: A' = [[A, 0], [C, 0]], B' = [B; D], C' = [0 .. 0, 1], D' = 0.
    """
    nk, ny = A.shape[0], B.shape[1]
    Ad = np.block([[A, np.zeros((nk, 1))], [C, np.zeros((1, 1))]])
    Bd = np.vstack([B, D])
    Cd = np.hstack([np.zeros((1, nk)), np.ones((1, 1))])
    return Ad, Bd, Cd, np.zeros((1, ny))


def float_error_bound(A, B, C, D, blocks, *, delay: bool, form: str, phi: float, y, xi, i_ref,
                      unit_roundoff: float = 2.0 ** -24) -> np.ndarray:
    """Bound on |i_ref_float - i_ref_exact| (A) of the generated float upper step along a trajectory.

    Derivation (first order in the unit roundoff u = 2^-24 of IEEE single precision; Higham,
    *Accuracy and Stability of Numerical Algorithms*, ch. 3). One C step computes each new state
    x_i+ = sum_t a_t z_t (z = [xi; y], the non-zero coefficients of row i of [A B]) and
    u = sum_t c_t z_t from float coefficients a_t (1 + d), |d| <= u (the 9-digit literals) and float
    inputs y (1 + d) (the caller's double rounded to float). A float dot product of n terms has
    error <= gamma_n sum |a_t z_t|, gamma_n = n u / (1 - n u); with the two representation errors
    the local error of row i is |eta_i| <= gamma_(n_i + 2) sum_t |a_t| |z_t|, evaluated on the exact
    trajectory (xi, y). The state error obeys e[k+1] = A e[k] + eta[k]. In the modal realization A
    is block diagonal with scaled rotations, ||A_b v|| = r_b ||v|| (r_b = |z_b|), so per block
    ||e_b[k+1]|| <= r_b ||e_b[k]|| + ||eta_b[k]|| exactly (for other forms the whole A is one block
    with r = ||A||_2, valid but loose). The force error is |du| <= sum_b ||C_b|| ||e_b|| + |eta_out|;
    with one sample of delay the emitted output is the delay state, i.e. the previous sample's
    undelayed force (exact copy), so the bound is shifted by one sample. Finally i = u / phi in
    float adds the rounding of phi and of the division, <= 2 u |i|; the current limit is
    1-Lipschitz and so does not increase the error (its literal adds at most u |i|, included).
    Second-order terms (u^2, u |e|) are covered by the factor 1.001.

    Parameters
    ----------
    A, B, C, D : emitted realization (with the delay state if ``delay``).
    blocks : diagonal block sizes of the realization (without the delay state).
    y : (n, 2) inputs; xi : (n, nk) exact states BEFORE each step; i_ref : (n,) exact outputs (A).

    Returns
    -------
    (n,) bound per step (A).
    """
    from scipy.signal import lfilter

    A, B, C, D = (np.atleast_2d(np.asarray(m, float)) for m in (A, B, C, D))
    y = np.asarray(y, float)
    xi = np.asarray(xi, float)
    u = unit_roundoff
    gam = lambda n: n * u / (1 - n * u)  # noqa: E731
    nk0 = A.shape[0] - 1 if delay else A.shape[0]
    A0, B0 = A[:nk0, :nk0], B[:nk0]
    C0, D0 = (A[nk0, :nk0], B[nk0]) if delay else (C[0], D[0])
    Z = np.abs(np.hstack([xi[:, :nk0], y]))
    M = np.hstack([A0, B0])
    n_row = np.count_nonzero(M, axis=1)
    eta = (Z @ np.abs(M).T) * np.array([gam(n + 2) for n in n_row])[None, :]
    out_coef = np.concatenate([C0, D0])
    eta_out = gam(np.count_nonzero(out_coef) + 2) * (Z @ np.abs(out_coef))
    if form != "modal":
        blocks = (nk0,)
    err_u = eta_out.copy()
    k = 0
    for nb in blocks:
        sl = slice(k, k + nb)
        r = float(np.linalg.norm(A0[sl, sl], 2))
        eta_b = np.linalg.norm(eta[:, sl], axis=1)
        e_b = lfilter([0.0, 1.0], [1.0, -r], eta_b)  # error of the state before each step
        err_u += float(np.linalg.norm(C0[sl])) * e_b
        k += nb
    if delay:
        err_u = np.concatenate([[0.0], err_u[:-1]])
    return 1.001 * (err_u / phi + 3 * u * np.abs(np.asarray(i_ref, float)))
