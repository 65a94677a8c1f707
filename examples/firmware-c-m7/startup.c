/* Reset, the vector table and semihosting for QEMU's Cortex-M7: copy .data,
   zero .bss, enable the FPU (the library is built hard-float), run main. */
#include <stdint.h>

#include "semihosting.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
void systick_handler(void);

void reset_handler(void) {
    uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata;) *dst++ = *src++;
    for (uint32_t *dst = &_sbss; dst < &_ebss;) *dst++ = 0;
    /* CPACR: full access to CP10 and CP11 (the FPU). */
    *(volatile uint32_t *)0xE000ED88 |= 0xFu << 20;
    __asm__ volatile("dsb\n isb" ::: "memory");
    semihosting_exit(main());
}

static void fault_handler(void) {
    semihosting_write("error: fault\n");
    semihosting_exit(1);
}

__attribute__((section(".vectors"), used)) static const void *const vectors[16] = {
    &_estack,        reset_handler, fault_handler, fault_handler, fault_handler, fault_handler,
    fault_handler,   0,             0,             0,             0,             fault_handler,
    fault_handler,   0,             fault_handler, systick_handler,
};
