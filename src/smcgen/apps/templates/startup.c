/* startup.c: the smallest start of a Cortex-M4F on the MPS2-AN386 board (QEMU -machine mps2-an386),
 * written by smcgen export --target cortex-m4.
 *
 * The vector table (initial stack pointer, reset handler, faults) sits at 0x0; the reset handler
 * switches the FPU on (CP10, CP11 full access, before any float instruction), copies .data from
 * its load address in flash to RAM (QEMU loads the ELF's sections at their load addresses) and
 * calls _start: newlib's crt0 (rdimon.specs: it clears .bss, sets up semihosting, calls main and
 * exit) or the size probe's own _start.  A fault stops in a loop (QEMU then hits its timeout).
 */
#include <stdint.h>

extern void _start(void);
extern uint32_t __stack_top, __etext, __data_start__, __data_end__;
void smcgen_reset(void);

static void smcgen_fault(void) {
    for (;;) {
    }
}

__attribute__((section(".isr_vector"), used)) void (*const smcgen_vectors[16])(void) = {
    (void (*)(void))(&__stack_top), /* initial SP: the top of RAM */
    smcgen_reset,                   /* reset */
    smcgen_fault,                   /* NMI */
    smcgen_fault,                   /* hard fault */
    smcgen_fault,                   /* memory management fault */
    smcgen_fault,                   /* bus fault */
    smcgen_fault,                   /* usage fault */
    0, 0, 0, 0,                     /* reserved */
    smcgen_fault,                   /* SVCall */
    smcgen_fault,                   /* debug monitor */
    0,                              /* reserved */
    smcgen_fault,                   /* PendSV */
    smcgen_fault,                   /* SysTick (not enabled as an interrupt) */
};

void smcgen_reset(void) {
    volatile uint32_t *cpacr = (volatile uint32_t *)0xE000ED88u;
    const uint32_t *src = &__etext;
    uint32_t *dst = &__data_start__;
    *cpacr |= (0xFu << 20);
    __asm volatile("dsb\n isb");
    while (dst < &__data_end__) {
        *dst++ = *src++;
    }
    _start();
    for (;;) {
    }
}
