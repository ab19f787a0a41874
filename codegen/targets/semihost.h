/* semihost.h -- ARM semihosting (bkpt 0xAB) for the QEMU PIL images: console output and exit code. */
#ifndef REGEN_SEMIHOST_H
#define REGEN_SEMIHOST_H

#include <stddef.h>

/** Write len bytes to the host's stdout (":tt"). */
void semihost_write(const char *buf, size_t len);
/** End the emulation; QEMU exits with this status (SYS_EXIT_EXTENDED). */
void semihost_exit(int status);

#endif
