/* Simulation kernel of codegen.simulate: the fixed-step loop of the two-layer closed loop.
 *
 * Mirrors codegen.simulate._python_loop operation by operation (same instants, same arithmetic in
 * double), so that both engines give the same result. Compiled once at run time by
 * codegen.simulate._load_kernel with the project's strict flags (codegen/cflags.py STRICT) plus
 * -O2 -fPIC -shared, and loaded with ctypes; the argument list is declared there (argtypes).
 * C99, no allocation, no global state: all arrays are owned by the caller.
 */
#include <math.h>
static double clip(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

/* A foreign C step function `real step(void *instance, real a, real b)` (the generated controllers);
 * its arguments are rounded to real exactly as ctypes rounds a Python float, its result widened. */
typedef void (*any_fn)(void);
typedef double (*step_d)(void *, double, double);
typedef float (*step_f)(void *, float, float);
typedef void (*applied_d)(void *, double);
typedef void (*applied_f)(void *, float);
typedef void (*state_fn)(const void *, double *);
static double call_step(any_fn fn, void *inst, int is_float, double a, double b)
{
    if (is_float) return (double)((step_f)fn)(inst, (float)a, (float)b);
    return ((step_d)fn)(inst, a, b);
}
static void call_applied(any_fn fn, void *inst, int is_float, double a)
{
    if (is_float) ((applied_f)fn)(inst, (float)a);
    else ((applied_d)fn)(inst, a);
}

/* Anti-windup of the reference upper controller (codegen.simulate.DiscreteUpper): a state that is
 * not within its limit (NaN included) resets the state to zero; returns 1 then. */
static int guard(int nk, double *xk, const double *xlim, double *ilast)
{
    int bad = 0;
    for (int j = 0; j < nk; ++j) if (!(fabs(xk[j]) <= xlim[j])) bad = 1;
    if (bad) {
        for (int j = 0; j < nk; ++j) xk[j] = 0.0;
        *ilast = 0.0;
    }
    return bad;
}

int sim_run(int n_lower, int m_sub, int ratio, long k0, int np_,
            const double *Phi, const double *Gu, const double *Gw, const double *w,
            int upper, int nk, const double *Ak, const double *Bk, const double *Ck, const double *Dk,
            double *xk, double *iref_hold, double phi, double i_max,
            int lower, double k1, double k2, double ts, double kaw, double umax, int aw,
            double *sigma, double *s, double *out_x, double *out_u, double *out_iref, double *out_imeas,
            any_fn ufn, void *uinst, int ufloat, any_fn lfn, void *linst, int lfloat,
            const double *law, const double *xlim, double *ilast, double *limited, double lumax,
            any_fn afn, any_fn sfn, int nks, double *xmax)
{
    double snew[64], xnew[64], xs[64];
    if (nks > 64) return -1;
    if (np_ > 64 || nk > 64) return -1;
    for (int k = 0; k < n_lower; ++k) {
        double y0 = s[0], y1 = s[1], i_meas = s[4], U;
        if (upper == 3) {
            if ((k0 + k) % ratio == 0) {
                /* supply saturation in the last upper period: report the measured current */
                if (limited[0] != 0.0 && afn != 0) call_applied(afn, uinst, ufloat, limited[1]);
                limited[0] = 0.0;
                *iref_hold = call_step(ufn, uinst, ufloat, y0, y1);
                if (sfn != 0) {         /* the block's state, for max |xi| */
                    ((state_fn)sfn)(uinst, xs);
                    for (int j = 0; j < nks; ++j) if (!(fabs(xs[j]) <= *xmax)) *xmax = fabs(xs[j]);
                }
            }
        } else if (upper == 1) {
            if ((k0 + k) % ratio == 0) {
                if (limited[0] != 0.0 && isfinite(limited[1])) {
                    /* limited[1]: the measured current of the period's last lower sample */
                    double du = clip(limited[1], -i_max, i_max) - *ilast;
                    if (du != 0.0) {
                        for (int j = 0; j < nk; ++j) xk[j] = xk[j] + law[j] * du;
                        *ilast += du;
                        (void)guard(nk, xk, xlim, ilast);
                    }
                }
                limited[0] = 0.0;
                double u = 0.0;
                for (int j = 0; j < nk; ++j) u += Ck[j] * xk[j];
                u += Dk[0] * y0 + Dk[1] * y1;
                for (int i = 0; i < nk; ++i) {
                    double a = 0.0;
                    for (int j = 0; j < nk; ++j) a += Ak[i * nk + j] * xk[j];
                    xnew[i] = a + (Bk[2 * i] * y0 + Bk[2 * i + 1] * y1);
                }
                for (int i = 0; i < nk; ++i) xk[i] = xnew[i];
                double i_u = u / phi;
                if (i_u > i_max || i_u < -i_max) {
                    double lim = i_u > 0 ? i_max : -i_max;
                    for (int j = 0; j < nk; ++j) xk[j] = xk[j] + law[j] * (lim - i_u);
                    i_u = lim;
                }
                for (int j = 0; j < nk; ++j) if (!(fabs(xk[j]) <= *xmax)) *xmax = fabs(xk[j]);
                if (guard(nk, xk, xlim, ilast)) i_u = 0.0;
                *ilast = i_u;
                *iref_hold = i_u;
            }
        } else if (upper == 2) {
            double u = 0.0;
            for (int j = 0; j < nk; ++j) u += Ck[j] * s[5 + j];
            u += Dk[0] * y0 + Dk[1] * y1;
            *iref_hold = clip(u / phi, -i_max, i_max);
        } else {
            *iref_hold = 0.0;
        }
        double i_ref = *iref_hold;
        if (lower == 3) {
            U = call_step(lfn, linst, lfloat, i_ref, i_meas);
            if (fabs(U) >= lumax) limited[0] = 1.0;   /* the generated step clamps to exactly U_MAX */
        } else if (lower == 2) {
            double u_unsat = -k1 * i_meas - k2 * (*sigma);
            U = clip(u_unsat, -umax, umax);
            int sat = U != u_unsat;
            if (sat) limited[0] = 1.0;
            double e = i_meas - i_ref;
            if (aw == 1) {
                *sigma += ts * (e + kaw * (u_unsat - U));
            } else if (aw == 2) {
                int pushing = sat && ((u_unsat > umax && e < 0) || (u_unsat < -umax && e > 0));
                if (!pushing) *sigma += ts * e;
            } else {
                *sigma += ts * e;
            }
        } else if (lower == 0) {
            U = phi * (s[1] - s[3]);          /* open circuit: terminal voltage = back-EMF */
        } else {
            U = 0.0;
        }
        limited[1] = i_meas;
        out_u[k] = U;
        out_iref[k] = i_ref;
        out_imeas[k] = i_meas;
        double Uin = lower == 0 ? 0.0 : U;
        for (int m = 0; m < m_sub; ++m) {
            double wk = w[k * m_sub + m];
            for (int i = 0; i < np_; ++i) {
                double a = 0.0;
                for (int j = 0; j < np_; ++j) a += Phi[i * np_ + j] * s[j];
                snew[i] = a + (Gu[i] * Uin + Gw[i] * wk);
            }
            for (int i = 0; i < np_; ++i) s[i] = snew[i];
            double *o = out_x + 5 * (k * m_sub + m);
            for (int i = 0; i < 5; ++i) o[i] = s[i];
        }
    }
    return 0;
}
