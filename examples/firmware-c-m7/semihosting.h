/* ARM semihosting, as QEMU's -semihosting-config enable=on implements it. */
#ifndef SEMIHOSTING_H
#define SEMIHOSTING_H
#include <stdint.h>

static inline int semihosting_call(int op, const void *arg) {
    register int r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

/* SYS_OPEN ":tt" for writing (mode 4) is the host's stdout, as the Rust
   firmware's hprintln uses it (SYS_WRITE0 would go to QEMU's stderr). */
static inline int semihosting_stdout(void) {
    static int handle = -1;
    if (handle < 0) {
        const uint32_t args[3] = {(uint32_t)(uintptr_t)":tt", 4, 3};
        handle = semihosting_call(0x01, args);
    }
    return handle;
}

/* SYS_WRITE of a NUL-terminated string to stdout. */
static inline void semihosting_write(const char *s) {
    uint32_t len = 0;
    while (s[len]) len++;
    const uint32_t args[3] = {(uint32_t)semihosting_stdout(), (uint32_t)(uintptr_t)s, len};
    semihosting_call(0x05, args);
}

/* SYS_EXIT: 0 as ADP_Stopped_ApplicationExit (QEMU exits 0), else a run-time error (QEMU exits 1). */
static inline __attribute__((noreturn)) void semihosting_exit(int code) {
    semihosting_call(0x18, (const void *)(uintptr_t)(code == 0 ? 0x20026 : 0x20024));
    for (;;) __asm__ volatile("wfi");
}
#endif
