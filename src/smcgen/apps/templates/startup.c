/* minimal Cortex-M4F startup for the MPS2-AN386 */
#include <stdint.h>
extern void _start(void);
extern uint32_t __stack_top, __etext, __data_start__, __data_end__;
void smcgen_reset(void);
static void smcgen_fault(void) { for (;;) { } }
__attribute__((section(".isr_vector"), used))
void (*const smcgen_vectors[16])(void) = {
    (void (*)(void))(&__stack_top), smcgen_reset, smcgen_fault, smcgen_fault, smcgen_fault, smcgen_fault, smcgen_fault,
    0, 0, 0, 0, smcgen_fault, smcgen_fault, 0, smcgen_fault, smcgen_fault};
void smcgen_reset(void) {
    volatile uint32_t *cpacr = (volatile uint32_t *)0xE000ED88u;
    *cpacr |= (0xFu << 20);  /* CP10, CP11 full access: the FPU on */
    __asm volatile("dsb\n isb");
    { const uint32_t *src = &__etext; uint32_t *dst = &__data_start__; while (dst < &__data_end__) { *dst++ = *src++; } }
    _start();
    for (;;) { }
}
