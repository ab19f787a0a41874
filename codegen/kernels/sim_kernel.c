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
static double call_step(any_fn fn, void *inst, int is_float, double a, double b)
{
    if (is_float) return (double)((step_f)fn)(inst, (float)a, (float)b);
    return ((step_d)fn)(inst, a, b);
}

int sim_run(int n_lower, int m_sub, int ratio, long k0, int np_,
            const double *Phi, const double *Gu, const double *Gw, const double *w,
            int upper, int nk, const double *Ak, const double *Bk, const double *Ck, const double *Dk,
            double *xk, double *iref_hold, double phi, double i_max,
            int lower, double k1, double k2, double ts, double kaw, double umax, int aw,
            double *sigma, double *s, double *out_x, double *out_u, double *out_iref, double *out_imeas,
            any_fn ufn, void *uinst, int ufloat, any_fn lfn, void *linst, int lfloat)
{
    double snew[64], xnew[64];
    if (np_ > 64 || nk > 64) return -1;
    for (int k = 0; k < n_lower; ++k) {
        double y0 = s[0], y1 = s[1], i_meas = s[4], U;
        if (upper == 3) {
            if ((k0 + k) % ratio == 0) *iref_hold = call_step(ufn, uinst, ufloat, y0, y1);
        } else if (upper == 1) {
            if ((k0 + k) % ratio == 0) {
                double u = 0.0;
                for (int j = 0; j < nk; ++j) u += Ck[j] * xk[j];
                u += Dk[0] * y0 + Dk[1] * y1;
                for (int i = 0; i < nk; ++i) {
                    double a = 0.0;
                    for (int j = 0; j < nk; ++j) a += Ak[i * nk + j] * xk[j];
                    xnew[i] = a + (Bk[2 * i] * y0 + Bk[2 * i + 1] * y1);
                }
                for (int i = 0; i < nk; ++i) xk[i] = xnew[i];
                *iref_hold = clip(u / phi, -i_max, i_max);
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
        } else if (lower == 2) {
            double u_unsat = -k1 * i_meas - k2 * (*sigma);
            U = clip(u_unsat, -umax, umax);
            int sat = U != u_unsat;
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
