/*
 * pil.c -- processor-in-the-loop test program: runs the generated two-layer controller over a fixed
 * input sequence (pil_data.h) and prints every output, one line per upper sample:
 *     i_ref fault U_0 sat_0 ... U_{R-1} sat_{R-1}
 * (R lower samples per upper sample). Integers print in decimal; floating-point values as the hex
 * bit pattern of the IEEE value, so host and target outputs compare exactly as text.
 * pil_config.h maps the PIL_* names onto the generated API (fixed or float).
 *
 * Build modes: default = print (host: stdio; target: semihosting); -DPIL_BENCH_UPPER=N or
 * -DPIL_BENCH_CURRENT=N = run N steps of one function and print nothing (instruction counting);
 * with -DPIL_BENCH_BASELINE the same loop without the call; -DPIL_COUNT = the print mode's loop
 * over the whole sequence, the outputs stored to a volatile sink instead of printed (per-step
 * instruction counts from QEMU's execution trace, codegen/targets/pilrun.py).
 */
#include <stdint.h>
#include <string.h>
#include "pil_config.h"
#include "pil_data.h"

#if defined(PIL_COUNT)
/* keeps every output observable: the calls and their results are not optimised away */
volatile PIL_SIGNAL_T pil_sink;
volatile uint32_t pil_status_sink;
/* the number of upper samples run, read at run time: -DPIL_COUNT_N=k changes this datum only,
 * not the code (a check runs the program cut after k and k + 1 samples) */
#if !defined(PIL_COUNT_N)
#define PIL_COUNT_N PIL_N_UPPER
#endif
volatile uint32_t pil_count_n = (uint32_t)PIL_COUNT_N;

int main(void)
{
    PIL_UPPER_T up;
    PIL_CURRENT_T cur;
    uint32_t k, j;
    const uint32_t n = pil_count_n < (uint32_t)PIL_N_UPPER ? pil_count_n : (uint32_t)PIL_N_UPPER;
    PIL_UPPER_INIT(&up);
    PIL_CURRENT_INIT(&cur);
    for (k = 0u; k < n; ++k) {
        const PIL_SIGNAL_T i_ref = PIL_UPPER_STEP(&up, pil_stroke[k], pil_body_velocity[k]);
        pil_sink = i_ref;
        pil_status_sink = (uint32_t)PIL_UPPER_FAULT(&up);
        for (j = 0u; j < (uint32_t)PIL_RATIO; ++j) {
            pil_sink = PIL_CURRENT_STEP(&cur, i_ref, pil_i_meas[k * PIL_RATIO + j]);
            pil_status_sink = (uint32_t)PIL_CURRENT_SAT(&cur);
        }
    }
    return 0;
}
#else
#if !(defined(PIL_BENCH_UPPER) || defined(PIL_BENCH_CURRENT))
#if defined(PIL_HOST)
#include <stdio.h>
static void out_write(const char *buf, size_t len)
{
    (void)fwrite(buf, 1, len, stdout);
}
#else
#include "semihost.h"
static void out_write(const char *buf, size_t len)
{
    semihost_write(buf, len);
}
#endif

typedef struct {
    char buf[512];
    size_t n;
} out_t;

static void out_flush(out_t *o)
{
    if (o->n > 0u) {
        out_write(o->buf, o->n);
        o->n = 0u;
    }
}

static void out_char(out_t *o, char c)
{
    if (o->n == sizeof o->buf) {
        out_flush(o);
    }
    o->buf[o->n++] = c;
}

static void out_int(out_t *o, int32_t v)
{
    char tmp[12];
    int k = 0;
    uint32_t m = v < 0 ? 0u - (uint32_t)v : (uint32_t)v;
    do {
        tmp[k++] = (char)('0' + (int)(m % 10u));
        m /= 10u;
    } while (m != 0u);
    if (v < 0) {
        out_char(o, '-');
    }
    while (k > 0) {
        out_char(o, tmp[--k]);
    }
}

#if PIL_FLOAT
static void out_float(out_t *o, float v)
{
    static const char hex[] = "0123456789abcdef";
    uint32_t bits;
    int k;
    memcpy(&bits, &v, sizeof bits);
    for (k = 28; k >= 0; k -= 4) {
        out_char(o, hex[(bits >> k) & 0xFu]);
    }
}
#define OUT_VALUE(o, v) out_float((o), (v))
#else
#define OUT_VALUE(o, v) out_int((o), (int32_t)(v))
#endif
#endif /* not a bench build */

#if defined(PIL_BENCH_UPPER) || defined(PIL_BENCH_CURRENT)
/* keeps the result observable so that the calls are not optimised away */
volatile PIL_SIGNAL_T pil_sink;
#if defined(PIL_BENCH_BASELINE)
/* the same loop without the call: its cost is subtracted ("call included", harness excluded) */
#define BENCH_UPPER(s, a, b) ((PIL_SIGNAL_T)((a) + (b)))
#define BENCH_CURRENT(s, a, b) ((PIL_SIGNAL_T)((a) + (b)))
#else
#define BENCH_UPPER(s, a, b) PIL_UPPER_STEP((s), (a), (b))
#define BENCH_CURRENT(s, a, b) PIL_CURRENT_STEP((s), (a), (b))
#endif

int main(void)
{
    PIL_UPPER_T up;
    PIL_CURRENT_T cur;
    uint32_t k, i = 0u, j = 7u;
    PIL_UPPER_INIT(&up);
    PIL_CURRENT_INIT(&cur);
    (void)j;
    (void)i;
#if defined(PIL_BENCH_UPPER)
    for (k = 0u; k < (uint32_t)PIL_BENCH_UPPER; ++k) {
        pil_sink = BENCH_UPPER(&up, pil_stroke[i], pil_body_velocity[i]);
        if (++i == PIL_N_UPPER) {
            i = 0u;
        }
    }
#else
    for (k = 0u; k < (uint32_t)PIL_BENCH_CURRENT; ++k) {
        pil_sink = BENCH_CURRENT(&cur, pil_i_meas[j], pil_i_meas[i]);
        if (++i == PIL_N_UPPER * PIL_RATIO) {
            i = 0u;
        }
        if (++j == PIL_N_UPPER * PIL_RATIO) {
            j = 0u;
        }
    }
#endif
    return 0;
}
#else
int main(void)
{
    PIL_UPPER_T up;
    PIL_CURRENT_T cur;
    out_t o;
    uint32_t k, j;
    o.n = 0u;
    PIL_UPPER_INIT(&up);
    PIL_CURRENT_INIT(&cur);
    for (k = 0u; k < (uint32_t)PIL_N_UPPER; ++k) {
        const PIL_SIGNAL_T i_ref = PIL_UPPER_STEP(&up, pil_stroke[k], pil_body_velocity[k]);
        OUT_VALUE(&o, i_ref);
        out_char(&o, ' ');
        out_int(&o, (int32_t)PIL_UPPER_FAULT(&up));
        for (j = 0u; j < (uint32_t)PIL_RATIO; ++j) {
            const PIL_SIGNAL_T u = PIL_CURRENT_STEP(&cur, i_ref, pil_i_meas[k * PIL_RATIO + j]);
            out_char(&o, ' ');
            OUT_VALUE(&o, u);
            out_char(&o, ' ');
            out_int(&o, (int32_t)PIL_CURRENT_SAT(&cur));
        }
        out_char(&o, '\n');
    }
    out_flush(&o);
    return 0;
}
#endif
#endif /* PIL_COUNT */
