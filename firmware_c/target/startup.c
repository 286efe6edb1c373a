/* Reset for the emulated STM32F405 (QEMU netduinoplus2): data and bss, the FPU on, main. */
#include <stdint.h>

#include "semihost.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);

void reset_handler(void)
{
    uint32_t *src = &_sidata, *dst = &_sdata;
    while (dst < &_edata) {
        *dst++ = *src++;
    }
    for (dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0u;
    }
    volatile uint32_t *cpacr = (volatile uint32_t *)0xE000ED88u;
    *cpacr |= 0xFu << 20; /* CP10, CP11: full access to the FPU */
    __asm__ volatile("dsb\n isb");
    sh_exit(main());
}

static void hang(void)
{
    sh_exit(99); /* a fault: report it, never hang the emulator */
}

__attribute__((section(".isr_vector"), used)) static const void *const vectors[16] = {
    &_estack, (const void *)reset_handler, (const void *)hang, (const void *)hang, (const void *)hang, (const void *)hang,
    (const void *)hang, 0, 0, 0, 0, (const void *)hang, (const void *)hang, 0, (const void *)hang, (const void *)hang,
};
