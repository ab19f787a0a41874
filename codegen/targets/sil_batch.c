/*
 * sil_batch.c -- host SIL harness (ctypes): runs the generated blocks over input arrays and exposes
 * instance sizes and single steps, through the PIL_* names of pil_config.h.
 */
#include <stddef.h>
#include <stdint.h>
#include "pil_config.h"

size_t sil_upper_size(void);
size_t sil_current_size(void);
void sil_upper_init(void *s);
void sil_current_init(void *s);
PIL_SIGNAL_T sil_upper_step(void *s, PIL_SIGNAL_T stroke, PIL_SIGNAL_T body_velocity, unsigned int *status);
PIL_SIGNAL_T sil_current_step(void *s, PIL_SIGNAL_T i_ref, PIL_SIGNAL_T i_meas, unsigned int *status);
#if defined(PIL_UPPER_APPLIED)
void sil_upper_applied(void *s, PIL_SIGNAL_T i_applied);

/* the anti-windup report of a supply-limited period (<prefix>_upper_applied) */
void sil_upper_applied(void *s, PIL_SIGNAL_T i_applied)
{
    PIL_UPPER_APPLIED((PIL_UPPER_T *)s, i_applied);
}
#endif
void sil_batch_upper(uint32_t n, const PIL_SIGNAL_T *stroke, const PIL_SIGNAL_T *body_velocity,
                     PIL_SIGNAL_T *i_ref, unsigned int *status);
void sil_batch_current(uint32_t n, const PIL_SIGNAL_T *i_ref, const PIL_SIGNAL_T *i_meas,
                       PIL_SIGNAL_T *u, unsigned int *status);

size_t sil_upper_size(void)
{
    return sizeof(PIL_UPPER_T);
}

size_t sil_current_size(void)
{
    return sizeof(PIL_CURRENT_T);
}

void sil_upper_init(void *s)
{
    PIL_UPPER_INIT((PIL_UPPER_T *)s);
}

void sil_current_init(void *s)
{
    PIL_CURRENT_INIT((PIL_CURRENT_T *)s);
}

PIL_SIGNAL_T sil_upper_step(void *s, PIL_SIGNAL_T stroke, PIL_SIGNAL_T body_velocity, unsigned int *status)
{
    PIL_UPPER_T *u = (PIL_UPPER_T *)s;
    const PIL_SIGNAL_T out = PIL_UPPER_STEP(u, stroke, body_velocity);
    *status = (unsigned int)PIL_UPPER_FAULT(u);
    return out;
}

PIL_SIGNAL_T sil_current_step(void *s, PIL_SIGNAL_T i_ref, PIL_SIGNAL_T i_meas, unsigned int *status)
{
    PIL_CURRENT_T *c = (PIL_CURRENT_T *)s;
    const PIL_SIGNAL_T out = PIL_CURRENT_STEP(c, i_ref, i_meas);
    *status = (unsigned int)PIL_CURRENT_SAT(c);
    return out;
}

void sil_batch_upper(uint32_t n, const PIL_SIGNAL_T *stroke, const PIL_SIGNAL_T *body_velocity,
                     PIL_SIGNAL_T *i_ref, unsigned int *status)
{
    PIL_UPPER_T s;
    uint32_t k;
    PIL_UPPER_INIT(&s);
    for (k = 0u; k < n; ++k) {
        i_ref[k] = PIL_UPPER_STEP(&s, stroke[k], body_velocity[k]);
        status[k] = (unsigned int)PIL_UPPER_FAULT(&s);
    }
}

void sil_batch_current(uint32_t n, const PIL_SIGNAL_T *i_ref, const PIL_SIGNAL_T *i_meas,
                       PIL_SIGNAL_T *u, unsigned int *status)
{
    PIL_CURRENT_T s;
    uint32_t k;
    PIL_CURRENT_INIT(&s);
    for (k = 0u; k < n; ++k) {
        u[k] = PIL_CURRENT_STEP(&s, i_ref[k], i_meas[k]);
        status[k] = (unsigned int)PIL_CURRENT_SAT(&s);
    }
}

#if defined(PIL_CTRL_T)
void sil_batch_ctrl(uint32_t n, const PIL_SIGNAL_T *stroke, const PIL_SIGNAL_T *body_velocity,
                    const PIL_SIGNAL_T *i_meas, PIL_SIGNAL_T *u);

void sil_batch_ctrl(uint32_t n, const PIL_SIGNAL_T *stroke, const PIL_SIGNAL_T *body_velocity,
                    const PIL_SIGNAL_T *i_meas, PIL_SIGNAL_T *u)
{
    PIL_CTRL_T s;
    uint32_t k;
    PIL_CTRL_INIT(&s);
    for (k = 0u; k < n; ++k) {
        u[k] = PIL_CTRL_STEP(&s, stroke[k], body_velocity[k], i_meas[k]);
    }
}
#endif
