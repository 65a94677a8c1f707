/* eomap from C on a Cortex-M7: the same baked scenes as the Rust firmware
   (examples/firmware-m7), through the C API of include/eomap.h. Prints, as
   the Rust firmware does:
     scene 3 raster 1a2b3c4d eom 5e6f7a8b raster-ticks 1234 ticks 4321000
     stack-peak 2048
   and first the refusals of bad input, one line each:
     refuse <what> <status name>
   Built with EOMAP_VERIFY (and eomap-ffi's `verify` feature), the blob's
   Ed25519 signature is checked against the baked public key before the blob
   is parsed (`verify ticks N`), and a tampered blob, another key's signature
   and a short signature are refused first.
   Under qemu -icount shift=0 one SysTick tick (25 MHz core clock) is 40 instructions. */
#include <stddef.h>
#include <stdint.h>

#include "eomap.h"
#include "semihosting.h"

extern const uint8_t eomap_blob[];
extern const size_t eomap_blob_len;
extern const uint8_t eomap_scenes[];
extern const size_t eomap_scenes_len;
#if defined(EOMAP_VERIFY)
extern const uint8_t eomap_sig[];
extern const size_t eomap_sig_len;
extern const uint8_t eomap_public_key[];
extern const uint8_t eomap_tampered[];
extern const size_t eomap_tampered_len;
extern const uint8_t eomap_foreign_sig[];
extern const size_t eomap_foreign_sig_len;
#endif

static eomap_model model;
static eomap_scene scene;
static eomap_raster raster;
static eomap_eom eom;
static uint8_t workspace[EOMAP_WORKSPACE_BYTES + 4] __attribute__((aligned(EOMAP_WORKSPACE_ALIGN)));

/* SysTick: wraps counted by its interrupt (24-bit counter). */
#define SYST_CSR (*(volatile uint32_t *)0xE000E010)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018)
#define RELOAD 0x00FFFFFFu
static volatile uint32_t wraps;
void systick_handler(void) { wraps++; }

static uint64_t ticks(void) {
    for (;;) {
        uint32_t before = wraps, current = SYST_CVR & RELOAD;
        if (wraps == before) return (uint64_t)before * (RELOAD + 1) + (RELOAD - current);
    }
}

/* Output without a C library: decimal and hex by hand. */
static char line[160];
static size_t at;
static void put(const char *s) { while (*s && at + 1 < sizeof line) line[at++] = *s++; }
static void put_u64(uint64_t v) {
    char digits[21];
    int n = 0;
    do digits[n++] = (char)('0' + v % 10); while ((v /= 10) && n < 20);
    while (n) { char c[2] = {digits[--n], 0}; put(c); }
}
static void put_hex32(uint32_t v) {
    for (int shift = 28; shift >= 0; shift -= 4) { char c[2] = {"0123456789abcdef"[(v >> shift) & 15], 0}; put(c); }
}
static void flush(void) { line[at++] = '\n'; line[at] = 0; semihosting_write(line); at = 0; }

static int failed(const char *what, eomap_status s) {
    put("error: "); put(what); put(": "); put(eomap_status_name(s)); flush();
    return 1;
}

/* Each call gets bad input and must answer with the expected status. */
static int refuse(const char *what, eomap_status got, eomap_status want) {
    put("refuse "); put(what); put(" "); put(eomap_status_name(got)); flush();
    return got != want;
}

static int bad_input(void) {
    int bad = 0;
    int32_t layer = 0;
    bad |= refuse("null-blob", eomap_model_init(NULL, 100, &model, &layer), EOMAP_STATUS_NULL_POINTER);
    bad |= refuse("null-model", eomap_model_init(eomap_blob, eomap_blob_len, NULL, &layer), EOMAP_STATUS_NULL_POINTER);
    bad |= refuse("short-blob", eomap_model_init(eomap_blob, 1000, &model, &layer), EOMAP_STATUS_TRUNCATED);
    bad |= refuse("foreign-blob", eomap_model_init(eomap_scenes, eomap_scenes_len, &model, &layer), EOMAP_STATUS_BAD_MAGIC);
    bad |= refuse("uninitialized-model",
                  eomap_predict(&model, &raster, workspace, EOMAP_WORKSPACE_BYTES, &eom), EOMAP_STATUS_NOT_INITIALIZED);
    bad |= refuse("uninitialized-scene", eomap_raster_draw(&raster, &scene), EOMAP_STATUS_NOT_INITIALIZED);
#if defined(EOMAP_VERIFY)
    bad |= refuse("tampered-blob",
                  eomap_model_init_signed(eomap_tampered, eomap_tampered_len, eomap_sig, eomap_sig_len,
                                          eomap_public_key, &model, &layer),
                  EOMAP_STATUS_BAD_SIGNATURE);
    bad |= refuse("foreign-key",
                  eomap_model_init_signed(eomap_blob, eomap_blob_len, eomap_foreign_sig, eomap_foreign_sig_len,
                                          eomap_public_key, &model, &layer),
                  EOMAP_STATUS_WRONG_KEY);
    bad |= refuse("short-signature",
                  eomap_model_init_signed(eomap_blob, eomap_blob_len, eomap_sig, eomap_sig_len - 1, eomap_public_key,
                                          &model, &layer),
                  EOMAP_STATUS_SIGNATURE_TRUNCATED);
    bad |= refuse("refused-model",
                  eomap_predict(&model, &raster, workspace, EOMAP_WORKSPACE_BYTES, &eom), EOMAP_STATUS_NOT_INITIALIZED);
#endif
    return bad;
}

int main(void) {
    SYST_RVR = RELOAD;
    SYST_CVR = 0;
    SYST_CSR = 0x7; /* core clock, interrupt, enable */

    /* Paint the stack below the current frame, to measure its peak. */
    extern uint32_t _ebss, _estack;
    uint32_t *sp;
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    for (uint32_t *p = &_ebss; p + 16 < sp; p++) *p = 0xA5A5A5A5u;

    if (bad_input()) return failed("bad input", EOMAP_STATUS_OK);
    int32_t layer = -1;
#if defined(EOMAP_VERIFY)
    uint64_t v0 = ticks();
    eomap_status s = eomap_model_init_signed(eomap_blob, eomap_blob_len, eomap_sig, eomap_sig_len, eomap_public_key,
                                             &model, &layer);
    uint64_t v1 = ticks();
    if (s != EOMAP_STATUS_OK) return failed("blob", s);
    /* The signed init parses too: its parse alone, timed, is taken off. */
    uint64_t p0 = ticks();
    s = eomap_model_init(eomap_blob, eomap_blob_len, &model, &layer);
    uint64_t p1 = ticks();
    if (s != EOMAP_STATUS_OK) return failed("blob", s);
    put("verify ticks "); put_u64((v1 - v0) - (p1 - p0)); flush();
#else
    eomap_status s = eomap_model_init(eomap_blob, eomap_blob_len, &model, &layer);
    if (s != EOMAP_STATUS_OK) return failed("blob", s);
#endif
    /* A workspace one byte off its alignment, and one byte short, are refused too. */
    if (refuse("misaligned-workspace", eomap_predict(&model, &raster, workspace + 1, EOMAP_WORKSPACE_BYTES, &eom),
               EOMAP_STATUS_MISALIGNED))
        return 1;
    if (refuse("short-workspace", eomap_predict(&model, &raster, workspace, EOMAP_WORKSPACE_BYTES - 1, &eom),
               EOMAP_STATUS_BUFFER_TOO_SMALL))
        return 1;

    put("eomap C firmware: blob "); put_u64(eomap_blob_len); put(" bytes"); flush();
    size_t count = 0;
    s = eomap_scene_count(eomap_scenes, eomap_scenes_len, &count);
    if (s != EOMAP_STATUS_OK) return failed("scenes", s);
    for (size_t i = 0; i < count; i++) {
        s = eomap_scene_decode(eomap_scenes, eomap_scenes_len, i, &scene);
        if (s != EOMAP_STATUS_OK) return failed("scene decode", s);
        uint64_t t0 = ticks();
        s = eomap_raster_draw(&raster, &scene);
        uint64_t t1 = ticks();
        if (s != EOMAP_STATUS_OK) return failed("rasterize", s);
        s = eomap_predict(&model, &raster, workspace, EOMAP_WORKSPACE_BYTES, &eom);
        uint64_t t2 = ticks();
        if (s != EOMAP_STATUS_OK) return failed("predict", s);
        put("scene "); put_u64(i);
        put(" raster "); put_hex32(eomap_raster_digest(&raster));
        put(" eom "); put_hex32(eomap_eom_digest(&eom));
        put(" raster-ticks "); put_u64(t1 - t0);
        put(" ticks "); put_u64(t2 - t1);
        flush();
    }
    uint32_t *p = &_ebss;
    while (p < &_estack && *p == 0xA5A5A5A5u) p++;
    put("stack-peak "); put_u64((uint64_t)((uintptr_t)&_estack - (uintptr_t)p)); flush();
    return 0;
}
