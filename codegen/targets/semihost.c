/* semihost.c -- minimal ARM semihosting client (Thumb: bkpt 0xAB, op in r0, argument block in r1). */
#include <stdint.h>
#include "semihost.h"

#define SYS_OPEN 0x01
#define SYS_WRITE 0x05
#define SYS_EXIT_EXTENDED 0x20
#define ADP_STOPPED_APPLICATION_EXIT 0x20026

static int semihost_call(int op, const void *arg)
{
    register int r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void semihost_write(const char *buf, size_t len)
{
    /* test-harness state (not part of the generated controller): the console handle */
    static int handle = -1;
    static const char tt[] = ":tt";
    uintptr_t write_args[3];
    if (handle < 0) {
        uintptr_t open_args[3];
        open_args[0] = (uintptr_t)tt;
        open_args[1] = 4; /* "w" */
        open_args[2] = sizeof(tt) - 1u;
        handle = semihost_call(SYS_OPEN, open_args);
    }
    write_args[0] = (uintptr_t)handle;
    write_args[1] = (uintptr_t)buf;
    write_args[2] = (uintptr_t)len;
    (void)semihost_call(SYS_WRITE, write_args);
}

void semihost_exit(int status)
{
    uintptr_t args[2];
    args[0] = ADP_STOPPED_APPLICATION_EXIT;
    args[1] = (uintptr_t)status;
    for (;;) {
        (void)semihost_call(SYS_EXIT_EXTENDED, args);
    }
}
