/* The C API from C on the host: a scene built from plain structs, one
   inference, the planner query, and every kind of bad input answered with
   its status. Prints `raster XXXXXXXX eom XXXXXXXX verdict C S R L` for the
   Rust side of the test to compare, then `N passed, M failed`. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "eomap.h"

static int passed, failed;

/* CRC-32 (IEEE), to make a blob with a valid checksum for another architecture. */
static uint32_t crc32(const uint8_t *p, size_t n) {
    uint32_t c = 0xFFFFFFFFu;
    for (size_t i = 0; i < n; i++) {
        c ^= p[i];
        for (int k = 0; k < 8; k++) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
    }
    return ~c;
}

static void expect(const char *what, eomap_status got, eomap_status want) {
    if (got == want) {
        passed++;
    } else {
        failed++;
        printf("FAIL %s: %s, expected %s\n", what, eomap_status_name(got), eomap_status_name(want));
    }
}

static eomap_model model;
static eomap_scene scene;
static eomap_raster raster;
static eomap_eom eom;

/* A straight track along y = `y` at `speed` m/s (negative: towards the ego), present at x = `x`. */
static eomap_track straight(uint8_t class, float x, float y, float speed, float heading) {
    eomap_track t;
    memset(&t, 0, sizeof t);
    t.agent_class = class;
    t.length = class == 0 ? 4.5f : 0.8f;
    t.width = class == 0 ? 1.9f : 0.8f;
    t.steps = EOMAP_HISTORY_LEN;
    for (int k = 0; k < EOMAP_HISTORY_LEN; k++) {
        float ago = 0.1f * (float)(EOMAP_HISTORY_LEN - 1 - k);
        t.poses[k].x = x - speed * ago * cosf(heading);
        t.poses[k].y = y - speed * ago * sinf(heading);
        t.poses[k].heading = heading;
        t.poses[k].observed = 1;
    }
    return t;
}

int main(int argc, char **argv) {
    if (argc != 2) return 2;
    FILE *f = fopen(argv[1], "rb");
    if (!f) return 2;
    static uint8_t blob[1 << 20] __attribute__((aligned(4)));
    size_t blob_len = fread(blob, 1, sizeof blob, f);
    fclose(f);

    /* The blob: good, and every way it can be bad. */
    int32_t layer = 99;
    expect("model init", eomap_model_init(blob, blob_len, &model, &layer), EOMAP_STATUS_OK);
    if (layer != -1) { failed++; printf("FAIL layer %d after a good blob\n", layer); }
    static eomap_model other;
    expect("null blob", eomap_model_init(NULL, blob_len, &other, NULL), EOMAP_STATUS_NULL_POINTER);
    expect("null model", eomap_model_init(blob, blob_len, NULL, NULL), EOMAP_STATUS_NULL_POINTER);
    /* The trade-off: a distributional blob moves by it, a map blob has none. */
    expect("model init again", eomap_model_init(blob, blob_len, &other, NULL), EOMAP_STATUS_OK);
    int32_t lambda = -1;
    eomap_status has = eomap_model_tradeoff(&other, &lambda);
    if (has == EOMAP_STATUS_OK) {
        if (lambda < 1 || lambda > (1 << 24)) { failed++; printf("FAIL trade-off %d\n", (int)lambda); }
        expect("set trade-off", eomap_model_set_tradeoff(&other, 1 << 20), EOMAP_STATUS_OK);
        expect("read it back", eomap_model_tradeoff(&other, &lambda), EOMAP_STATUS_OK);
        if (lambda != 1 << 20) { failed++; printf("FAIL trade-off read back %d\n", (int)lambda); }
        expect("trade-off 0", eomap_model_set_tradeoff(&other, 0), EOMAP_STATUS_BAD_TRADEOFF);
        expect("trade-off past 1", eomap_model_set_tradeoff(&other, (1 << 24) + 1), EOMAP_STATUS_BAD_TRADEOFF);
        /* The physics floor: none in the shipped blob, set, read back, refused past the horizon. */
        int32_t steps = 99;
        expect("floor", eomap_model_floor(&other, &steps), EOMAP_STATUS_OK);
        if (steps != -1) { failed++; printf("FAIL floor %d in a blob without one\n", (int)steps); }
        expect("set floor", eomap_model_set_floor(&other, 2), EOMAP_STATUS_OK);
        expect("read floor", eomap_model_floor(&other, &steps), EOMAP_STATUS_OK);
        if (steps != 2) { failed++; printf("FAIL floor read back %d\n", (int)steps); }
        expect("floor 31", eomap_model_set_floor(&other, 31), EOMAP_STATUS_BAD_TRADEOFF);
        expect("floor -2", eomap_model_set_floor(&other, -2), EOMAP_STATUS_BAD_TRADEOFF);
        expect("floor off", eomap_model_set_floor(&other, -1), EOMAP_STATUS_OK);
        expect("read floor off", eomap_model_floor(&other, &steps), EOMAP_STATUS_OK);
        if (steps != -1) { failed++; printf("FAIL floor off read back %d\n", (int)steps); }
        /* The dilated floor: set, read back with its dilation, refused past the horizon or 2 cells. */
        int32_t cells = -1;
        expect("set dilated floor", eomap_model_set_dilated_floor(&other, 1, 2), EOMAP_STATUS_OK);
        expect("read dilated floor", eomap_model_floor(&other, &steps), EOMAP_STATUS_OK);
        expect("read dilation", eomap_model_floor_dilation(&other, &cells), EOMAP_STATUS_OK);
        if (steps != 1 || cells != 2) { failed++; printf("FAIL dilated floor read back %d, %d\n", (int)steps, (int)cells); }
        expect("dilated floor 31", eomap_model_set_dilated_floor(&other, 31, 1), EOMAP_STATUS_BAD_TRADEOFF);
        expect("dilation 3", eomap_model_set_dilated_floor(&other, 1, 3), EOMAP_STATUS_BAD_TRADEOFF);
        expect("dilation -1", eomap_model_set_dilated_floor(&other, 1, -1), EOMAP_STATUS_BAD_TRADEOFF);
        expect("read after refusals", eomap_model_floor_dilation(&other, &cells), EOMAP_STATUS_OK);
        if (cells != 2) { failed++; printf("FAIL a refused dilation changed the model: %d\n", (int)cells); }
        expect("set plain floor", eomap_model_set_floor(&other, 1), EOMAP_STATUS_OK);
        expect("read plain", eomap_model_floor_dilation(&other, &cells), EOMAP_STATUS_OK);
        if (cells != 0) { failed++; printf("FAIL plain floor read as dilated\n"); }
        expect("floor off again", eomap_model_set_dilated_floor(&other, -1, 0), EOMAP_STATUS_OK);
        /* The tie margin: set, read back, refused out of range (the model unchanged). */
        int32_t base = -1, per_step = -1;
        expect("tie margin", eomap_model_tie_margin(&other, &base, &per_step), EOMAP_STATUS_OK);
        if (base < 0 || per_step < 0) { failed++; printf("FAIL tie margin %d, %d\n", (int)base, (int)per_step); }
        expect("set tie margin", eomap_model_set_tie_margin(&other, 1024, 192), EOMAP_STATUS_OK);
        expect("tie margin past 1", eomap_model_set_tie_margin(&other, 0, (1 << 24) + 1), EOMAP_STATUS_BAD_TRADEOFF);
        expect("tie margin below 0", eomap_model_set_tie_margin(&other, -1, 0), EOMAP_STATUS_BAD_TRADEOFF);
        expect("read tie margin", eomap_model_tie_margin(&other, &base, &per_step), EOMAP_STATUS_OK);
        if (base != 1024 || per_step != 192) { failed++; printf("FAIL tie margin read back %d, %d\n", (int)base, (int)per_step); }
        expect("null tie margin", eomap_model_tie_margin(&other, &base, NULL), EOMAP_STATUS_NULL_POINTER);
    } else {
        expect("map head has no trade-off", has, EOMAP_STATUS_BAD_TRADEOFF);
        expect("nor can one be set", eomap_model_set_tradeoff(&other, 1 << 20), EOMAP_STATUS_BAD_TRADEOFF);
        expect("nor a floor", eomap_model_set_floor(&other, 0), EOMAP_STATUS_BAD_TRADEOFF);
        expect("nor a tie margin", eomap_model_set_tie_margin(&other, 0, 0), EOMAP_STATUS_BAD_TRADEOFF);
    }
    expect("null trade-off", eomap_model_tradeoff(&other, NULL), EOMAP_STATUS_NULL_POINTER);
    expect("truncated", eomap_model_init(blob, blob_len - 1, &other, NULL), EOMAP_STATUS_TRUNCATED);
    static uint8_t damaged[1 << 20];
    memcpy(damaged, blob, blob_len);
    damaged[blob_len / 2] ^= 1;
    expect("checksum", eomap_model_init(damaged, blob_len, &other, NULL), EOMAP_STATUS_CHECKSUM);
    memcpy(damaged, blob, blob_len);
    damaged[0] = 'X';
    expect("magic", eomap_model_init(damaged, blob_len, &other, NULL), EOMAP_STATUS_BAD_MAGIC);
    memcpy(damaged, blob, blob_len);
    damaged[12] ^= 1; /* the architecture hash, checksum made valid again */
    uint32_t crc = crc32(damaged, blob_len - 4);
    memcpy(damaged + blob_len - 4, &crc, 4);
    expect("architecture", eomap_model_init(damaged, blob_len, &other, NULL), EOMAP_STATUS_ARCHITECTURE_MISMATCH);
    expect("predict with a refused model",
           eomap_predict(&other, &raster, NULL, 0, &eom), EOMAP_STATUS_NOT_INITIALIZED);

    /* The scene from plain structs. */
    expect("draw before init", eomap_raster_draw(&raster, &scene), EOMAP_STATUS_NOT_INITIALIZED);
    expect("scene init", eomap_scene_init(&scene, 4.6f, 1.9f), EOMAP_STATUS_OK);
    expect("scene init NaN", eomap_scene_init(&scene, NAN, 1.9f), EOMAP_STATUS_NON_FINITE);
    expect("scene init again", eomap_scene_init(&scene, 4.6f, 1.9f), EOMAP_STATUS_OK);
    eomap_track ego = straight(0, 0.0f, 0.0f, 8.0f, 0.0f);
    expect("ego", eomap_scene_set_ego(&scene, &ego), EOMAP_STATUS_OK);
    eomap_point right[2] = {{-10.0f, -1.75f}, {40.0f, -1.75f}};
    eomap_point left[2] = {{40.0f, 1.75f}, {-10.0f, 1.75f}};
    expect("lane", eomap_scene_push_lane(&scene, right, 2, 3.5f), EOMAP_STATUS_OK);
    expect("lane back", eomap_scene_push_lane(&scene, left, 2, 3.5f), EOMAP_STATUS_OK);
    eomap_track car = straight(0, 30.0f, 1.75f, 12.0f, 3.14159265f);
    expect("agent", eomap_scene_push_agent(&scene, &car), EOMAP_STATUS_OK);
    eomap_point crosswalk[4] = {{12.0f, -4.0f}, {15.0f, -4.0f}, {15.0f, 4.0f}, {12.0f, 4.0f}};
    expect("crosswalk", eomap_scene_push_crosswalk(&scene, crosswalk, 4), EOMAP_STATUS_OK);

    /* Bad scene input. */
    eomap_point nan_lane[2] = {{0.0f, 0.0f}, {NAN, 1.0f}};
    expect("NaN lane", eomap_scene_push_lane(&scene, nan_lane, 2, 3.5f), EOMAP_STATUS_NON_FINITE);
    eomap_point many[EOMAP_MAX_LANE_POINTS + 1];
    for (int i = 0; i <= EOMAP_MAX_LANE_POINTS; i++) { many[i].x = (float)i; many[i].y = 0.0f; }
    expect("too many points", eomap_scene_push_lane(&scene, many, EOMAP_MAX_LANE_POINTS + 1, 3.5f), EOMAP_STATUS_CAPACITY);
    expect("null points", eomap_scene_push_lane(&scene, NULL, 2, 3.5f), EOMAP_STATUS_NULL_POINTER);
    eomap_point two[2] = {{0.0f, 0.0f}, {1.0f, 1.0f}};
    expect("polygon of two corners", eomap_scene_push_drivable(&scene, two, 2), EOMAP_STATUS_DEGENERATE_SHAPE);
    eomap_track bad = car;
    bad.agent_class = 7;
    expect("unknown class", eomap_scene_push_agent(&scene, &bad), EOMAP_STATUS_SHAPE);
    bad = car;
    bad.steps = EOMAP_HISTORY_LEN + 1;
    expect("too many steps", eomap_scene_push_agent(&scene, &bad), EOMAP_STATUS_CAPACITY);
    expect("null track", eomap_scene_push_agent(&scene, NULL), EOMAP_STATUS_NULL_POINTER);

    /* Inference, with the workspace checked. */
    expect("draw", eomap_raster_draw(&raster, &scene), EOMAP_STATUS_OK);
    static uint8_t workspace[EOMAP_WORKSPACE_BYTES + 8] __attribute__((aligned(8)));
    expect("null workspace", eomap_predict(&model, &raster, NULL, EOMAP_WORKSPACE_BYTES, &eom), EOMAP_STATUS_NULL_POINTER);
    expect("short workspace", eomap_predict(&model, &raster, workspace, EOMAP_WORKSPACE_BYTES - 1, &eom),
           EOMAP_STATUS_BUFFER_TOO_SMALL);
    expect("misaligned workspace", eomap_predict(&model, &raster, workspace + 1, EOMAP_WORKSPACE_BYTES, &eom),
           EOMAP_STATUS_MISALIGNED);
    expect("null eom", eomap_predict(&model, &raster, workspace, EOMAP_WORKSPACE_BYTES, NULL), EOMAP_STATUS_NULL_POINTER);
    expect("predict", eomap_predict(&model, &raster, workspace, EOMAP_WORKSPACE_BYTES, &eom), EOMAP_STATUS_OK);

    /* The planner: straight ahead at 10 m/s for 3 s. */
    eomap_pose path[30];
    for (int k = 0; k < 30; k++) { path[k].x = 1.0f * (float)k; path[k].y = 0.0f; path[k].heading = 0.0f; path[k].observed = 1; }
    eomap_verdict v;
    expect("first conflict", eomap_first_conflict(&eom, path, 30, 4.6f, 1.9f, 2, &v), EOMAP_STATUS_OK);
    expect("NaN box", eomap_first_conflict(&eom, path, 30, NAN, 1.9f, 2, &v), EOMAP_STATUS_NON_FINITE);
    expect("no box", eomap_first_conflict(&eom, path, 30, 0.0f, 1.9f, 2, &v), EOMAP_STATUS_DEGENERATE_SHAPE);
    expect("null verdict", eomap_first_conflict(&eom, path, 30, 4.6f, 1.9f, 2, NULL), EOMAP_STATUS_NULL_POINTER);
    if (strcmp(eomap_status_name(12345), "EOMAP_STATUS_UNKNOWN") != 0) { failed++; printf("FAIL unknown status name\n"); }

    printf("raster %08x eom %08x verdict %u %u %u %u %u\n", eomap_raster_digest(&raster), eomap_eom_digest(&eom),
           v.conflict, v.step, v.row, v.col, v.earliest_bits);
    printf("%d passed, %d failed\n", passed, failed);
    return failed != 0;
}
