/*
 * startup.c -- reset handler and vector table for the QEMU Cortex-M boards (mps2-an386, microbit).
 * Copies .data, zeroes .bss, enables the FPU when the build uses one, runs main() and hands its
 * return value to the host through semihosting. Any fault ends the run with status 255.
 */
#include <stdint.h>
#include "semihost.h"

extern uint32_t regen_data_load[], regen_data_start[], regen_data_end[], regen_bss_start[], regen_bss_end[];
extern uint32_t regen_stack_top[];
int main(void);
void Reset_Handler(void);
void Fault_Handler(void);
extern const uintptr_t vector_table[16];

__attribute__((section(".vectors"), used))
const uintptr_t vector_table[16] = {
    (uintptr_t)regen_stack_top,
    (uintptr_t)Reset_Handler,
    (uintptr_t)Fault_Handler, /* NMI */
    (uintptr_t)Fault_Handler, /* HardFault */
    (uintptr_t)Fault_Handler, /* MemManage */
    (uintptr_t)Fault_Handler, /* BusFault */
    (uintptr_t)Fault_Handler, /* UsageFault */
    0, 0, 0, 0,
    (uintptr_t)Fault_Handler, /* SVC */
    (uintptr_t)Fault_Handler, /* DebugMon */
    0,
    (uintptr_t)Fault_Handler, /* PendSV */
    (uintptr_t)Fault_Handler, /* SysTick */
};

void Reset_Handler(void)
{
    /* the linker symbols delimit the sections: their sizes in words from their addresses */
    const uintptr_t data_words = ((uintptr_t)regen_data_end - (uintptr_t)regen_data_start) / sizeof(uint32_t);
    const uintptr_t bss_words = ((uintptr_t)regen_bss_end - (uintptr_t)regen_bss_start) / sizeof(uint32_t);
    uintptr_t i;
    for (i = 0u; i < data_words; ++i) {
        regen_data_start[i] = regen_data_load[i];
    }
    for (i = 0u; i < bss_words; ++i) {
        regen_bss_start[i] = 0u;
    }
#if defined(__ARM_FP)
    /* CPACR: full access to CP10 and CP11 (the FPU) before any floating-point instruction */
    *(volatile uint32_t *)0xE000ED88u |= (0xFu << 20);
    __asm__ volatile("dsb\n\tisb" ::: "memory");
#endif
    semihost_exit(main());
}

void Fault_Handler(void)
{
    semihost_exit(255);
}
