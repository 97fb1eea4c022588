/*
 * A C client of libupres, built with the system C compiler by tests/capi.rs.
 *
 *   capi_test scene  <dir>   a small scene over several frames, colliders, checkpoints,
 *                            and every error path (NULLs, bad sizes, bad data)
 *   capi_test panic          the test-only panic hook comes back as UPRES_PANIC and the
 *                            process (and the engine) keep working
 *   capi_test states <dir>   200 checkpoints truncated or edited at random are refused, in
 *                            memory and from files; a checkpoint restores its own parameters
 *                            whatever engine the host had; engines are freed after errors
 *   capi_test threads        two engines stepped from two threads at once give the same
 *                            surfaces as the same two runs one after the other
 *
 * tests/capi.rs also builds it with -fsanitize=address,undefined and runs every mode.
 * Prints "ok <what>" lines; exits non-zero on the first failed check.
 */
#define _POSIX_C_SOURCE 200809L
#include "upres.h"

#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* The panic hook's variable exists only in test builds (cargo feature `test-hooks`), so it is
 * not in upres.h: tests/capi.rs passes it with -D. */
#ifndef UPRES_TEST_PANIC_ENV
#error "compile with -DUPRES_TEST_PANIC_ENV='\"UPRES_TEST_PANIC_IN_STEP\"'"
#endif

static int failures = 0;

#define CHECK(cond, ...)                                                                       \
    do {                                                                                       \
        if (!(cond)) {                                                                         \
            fprintf(stderr, "FAILED %s:%d: %s: ", __FILE__, __LINE__, #cond);                  \
            fprintf(stderr, __VA_ARGS__);                                                      \
            fprintf(stderr, "\n");                                                             \
            exit(1);                                                                           \
        }                                                                                      \
    } while (0)

static const char *last_error(void) {
    static char buf[4096];
    size_t need = upres_last_error_length();
    if (need == 0) return "";
    if (need > sizeof buf) return "(message too long for the test buffer)";
    if (upres_last_error_message(buf, sizeof buf) != UPRES_OK) return "(no message)";
    return buf;
}

/* Expects `call` to return `status` with a non-empty message containing `needle`. */
#define EXPECT_STATUS(call, status, needle)                                                    \
    do {                                                                                       \
        upres_status got_ = (call);                                                            \
        CHECK(got_ == (status), "%s returned %s (%s), expected %s", #call,                     \
              upres_status_name(got_), last_error(), upres_status_name(status));               \
        if ((status) != UPRES_OK) {                                                            \
            CHECK(upres_last_error_length() > 1, "no message after %s", #call);                \
            CHECK(strstr(last_error(), (needle)) != NULL, "message of %s: '%s' lacks '%s'",    \
                  #call, last_error(), (needle));                                              \
        } else {                                                                               \
            CHECK(upres_last_error_length() == 0, "message after success: %s", last_error());  \
        }                                                                                      \
    } while (0)

#define OK(call) EXPECT_STATUS(call, UPRES_OK, "")

/* Deterministic jitter in [-0.5, 0.5). */
static float jitter(uint64_t k) {
    k ^= k >> 33;
    k *= 0xff51afd7ed558ccdULL;
    k ^= k >> 33;
    k *= 0xc4ceb9fe1a85ec53ULL;
    k ^= k >> 33;
    return (float)(k >> 40) / (float)(1u << 24) - 0.5f;
}

/* A ball of particles (radius r, spacing lc/2) falling with velocity vy: frame f. */
typedef struct {
    size_t n;
    float *pos;
    float *vel;
    int64_t *ids;
} frame_t;

static frame_t ball(float lc, float r, float cy, float vy) {
    frame_t f = {0, NULL, NULL, NULL};
    float s = 0.5f * lc;
    int m = (int)(2.0f * r / s) + 1;
    size_t cap = (size_t)m * m * m;
    f.pos = malloc(cap * 3 * sizeof(float));
    f.vel = malloc(cap * 3 * sizeof(float));
    f.ids = malloc(cap * sizeof(int64_t));
    CHECK(f.pos && f.vel && f.ids, "out of memory");
    for (int k = 0; k < m; k++)
        for (int j = 0; j < m; j++)
            for (int i = 0; i < m; i++) {
                uint64_t key = (uint64_t)i | ((uint64_t)j << 21) | ((uint64_t)k << 42);
                float x = -r + i * s + 0.2f * s * jitter(3 * key + 1);
                float y = -r + j * s + 0.2f * s * jitter(3 * key + 2);
                float z = -r + k * s + 0.2f * s * jitter(3 * key + 3);
                if (x * x + y * y + z * z > r * r) continue;
                f.pos[3 * f.n + 0] = x;
                f.pos[3 * f.n + 1] = y + cy;
                f.pos[3 * f.n + 2] = z;
                f.vel[3 * f.n + 0] = 0.0f;
                f.vel[3 * f.n + 1] = vy;
                f.vel[3 * f.n + 2] = 0.0f;
                f.ids[f.n] = (int64_t)(key * 7 + 11); /* sparse, unique ids */
                f.n++;
            }
    return f;
}

static void free_frame(frame_t *f) {
    free(f->pos);
    free(f->vel);
    free(f->ids);
}

typedef struct {
    size_t n;
    float *pos, *rest, *nrm, *wave, *curv, *amp;
    uint64_t *ids;
} surface_t;

static surface_t copy_surface(const upres_engine *e) {
    surface_t s;
    memset(&s, 0, sizeof s);
    OK(upres_engine_point_count(e, &s.n));
    size_t n = s.n ? s.n : 1;
    s.pos = malloc(3 * n * sizeof(float));
    s.rest = malloc(3 * n * sizeof(float));
    s.nrm = malloc(3 * n * sizeof(float));
    s.wave = malloc(n * sizeof(float));
    s.curv = malloc(n * sizeof(float));
    s.amp = malloc(n * sizeof(float));
    s.ids = malloc(n * sizeof(uint64_t));
    OK(upres_engine_copy_attribute(e, UPRES_ATTRIBUTE_POSITION, s.pos, 3 * s.n));
    OK(upres_engine_copy_attribute(e, UPRES_ATTRIBUTE_REST, s.rest, 3 * s.n));
    OK(upres_engine_copy_attribute(e, UPRES_ATTRIBUTE_NORMAL, s.nrm, 3 * s.n));
    OK(upres_engine_copy_attribute(e, UPRES_ATTRIBUTE_WAVE, s.wave, s.n));
    OK(upres_engine_copy_attribute(e, UPRES_ATTRIBUTE_CURVATURE, s.curv, s.n));
    OK(upres_engine_copy_attribute(e, UPRES_ATTRIBUTE_AMP, s.amp, s.n));
    OK(upres_engine_copy_ids(e, s.ids, s.n));
    return s;
}

static int same_surface(const surface_t *a, const surface_t *b) {
    if (a->n != b->n) return 0;
    size_t n = a->n;
    return !memcmp(a->pos, b->pos, 3 * n * sizeof(float)) &&
           !memcmp(a->rest, b->rest, 3 * n * sizeof(float)) &&
           !memcmp(a->nrm, b->nrm, 3 * n * sizeof(float)) &&
           !memcmp(a->wave, b->wave, n * sizeof(float)) &&
           !memcmp(a->curv, b->curv, n * sizeof(float)) &&
           !memcmp(a->amp, b->amp, n * sizeof(float)) &&
           !memcmp(a->ids, b->ids, n * sizeof(uint64_t));
}

static void free_surface(surface_t *s) {
    free(s->pos);
    free(s->rest);
    free(s->nrm);
    free(s->wave);
    free(s->curv);
    free(s->amp);
    free(s->ids);
}

static int cmp_u64(const void *a, const void *b) {
    uint64_t x = *(const uint64_t *)a, y = *(const uint64_t *)b;
    return x < y ? -1 : x > y;
}

/* Counts, finiteness, unit normals, P = rest + wave N, unique ids. */
static void check_surface(const surface_t *s, float lc) {
    CHECK(s->n > 100, "only %zu surface points", s->n);
    for (size_t i = 0; i < s->n; i++) {
        for (int k = 0; k < 3; k++) {
            CHECK(isfinite(s->pos[3 * i + k]) && isfinite(s->rest[3 * i + k]) &&
                      isfinite(s->nrm[3 * i + k]),
                  "point %zu not finite", i);
            float p = s->rest[3 * i + k] + s->wave[i] * s->nrm[3 * i + k];
            CHECK(fabsf(p - s->pos[3 * i + k]) <= 1e-5f * (1.0f + fabsf(p)),
                  "point %zu: P != rest + wave N", i);
        }
        CHECK(isfinite(s->wave[i]) && isfinite(s->curv[i]) && isfinite(s->amp[i]),
              "scalars of point %zu not finite", i);
        CHECK(fabsf(s->wave[i]) <= 0.25f * lc * 1.0001f, "wave beyond the clamp");
        float nn = s->nrm[3 * i] * s->nrm[3 * i] + s->nrm[3 * i + 1] * s->nrm[3 * i + 1] +
                   s->nrm[3 * i + 2] * s->nrm[3 * i + 2];
        CHECK(fabsf(nn - 1.0f) < 1e-3f, "normal %zu not unit (%g)", i, nn);
    }
    uint64_t *ids = malloc(s->n * sizeof(uint64_t));
    memcpy(ids, s->ids, s->n * sizeof(uint64_t));
    qsort(ids, s->n, sizeof(uint64_t), cmp_u64);
    for (size_t i = 1; i < s->n; i++) CHECK(ids[i] != ids[i - 1], "duplicate id %llu",
                                            (unsigned long long)ids[i]);
    free(ids);
}

static void versions(void) {
    char expect[64];
    snprintf(expect, sizeof expect, "%d.%d.%d", UPRES_VERSION_MAJOR, UPRES_VERSION_MINOR,
             UPRES_VERSION_PATCH);
    CHECK(strcmp(expect, upres_version()) == 0, "header %s vs library %s", expect,
          upres_version());
    CHECK(upres_abi_version() == UPRES_ABI_VERSION, "ABI %u vs %u", upres_abi_version(),
          UPRES_ABI_VERSION);
    CHECK(strcmp(upres_status_name(UPRES_PANIC), "UPRES_PANIC") == 0, "status name");
    CHECK(strcmp(upres_status_name(12345), "UPRES_UNKNOWN_STATUS") == 0, "unknown status");
    printf("version %s abi %u\n", upres_version(), upres_abi_version());
}

static upres_engine *new_engine(float lc) {
    upres_params p;
    OK(upres_params_default(&p));
    p.lambda_c = lc;
    p.upres_factor = 3.0f;
    p.iterations_first = 10;
    upres_engine *e = NULL;
    OK(upres_engine_new(&p, &e));
    CHECK(e != NULL, "no engine");
    return e;
}

static void errors_of_creation(void) {
    upres_params p;
    upres_engine *sentinel = (upres_engine *)(uintptr_t)0x1;
    upres_engine *e = sentinel;
    EXPECT_STATUS(upres_params_default(NULL), UPRES_NULL_ARGUMENT, "out");
    OK(upres_params_default(&p));
    CHECK(p.upres_factor == 4.0f && p.octaves == 2 && p.lambda_c == 0.0f, "defaults");
    /* lambda_c left at 0: a parameter error naming it; *out untouched. */
    EXPECT_STATUS(upres_engine_new(&p, &e), UPRES_INVALID_PARAMETER, "lambda_c");
    CHECK(e == sentinel, "out written on failure");
    p.lambda_c = 0.1f;
    p.octaves = 99;
    EXPECT_STATUS(upres_engine_new(&p, &e), UPRES_INVALID_PARAMETER, "octaves");
    p.octaves = 2;
    p.lambda_f = 0.02f; /* with upres_factor still 4: both given */
    EXPECT_STATUS(upres_engine_new(&p, &e), UPRES_INVALID_PARAMETER, "lambda_f");
    EXPECT_STATUS(upres_engine_new(NULL, &e), UPRES_NULL_ARGUMENT, "params");
    EXPECT_STATUS(upres_engine_new(&p, NULL), UPRES_NULL_ARGUMENT, "out");
    CHECK(e == sentinel, "out written on failure");
    EXPECT_STATUS(upres_engine_new_from_json("{\"lambda_c\": 0.1, \"no_such_knob\": 1}", &e),
                  UPRES_INVALID_PARAMETER, "no_such_knob");
    EXPECT_STATUS(upres_engine_new_from_json("{not json", &e), UPRES_INVALID_PARAMETER, "JSON");
    EXPECT_STATUS(upres_engine_new_from_json(NULL, &e), UPRES_NULL_ARGUMENT, "json");
    EXPECT_STATUS(upres_engine_new_from_json("{\"lambda_c\": 0.1, \"upres_factor\": 0.5}", &e),
                  UPRES_INVALID_PARAMETER, "upres_factor");
    EXPECT_STATUS(upres_engine_new_from_json("{\"lambda_c\": 0.1, \"obstacles\": [{\"type\": "
                                             "\"sphere\", \"center\": [0,0,0], \"radius\": -1}]}",
                                             &e),
                  UPRES_INVALID_PARAMETER, "obstacles[0]");
    CHECK(e == sentinel, "out written on failure");
    OK(upres_engine_new_from_json("{\"lambda_c\": 0.1, \"upres_factor\": 3}", &e));
    CHECK(e != sentinel && e != NULL, "engine from JSON");
    upres_engine_free(e);
    upres_engine_free(NULL); /* no-op */

    /* The last-error getter: too small a buffer is refused and the message is kept. */
    EXPECT_STATUS(upres_engine_new(NULL, &e), UPRES_NULL_ARGUMENT, "params");
    size_t need = upres_last_error_length();
    char small[4] = {'x', 'x', 'x', 'x'};
    CHECK(upres_last_error_message(small, sizeof small) == UPRES_BUFFER_TOO_SMALL, "small");
    CHECK(small[0] == 'x', "small buffer written");
    CHECK(upres_last_error_message(NULL, 100) == UPRES_NULL_ARGUMENT, "NULL buffer");
    CHECK(upres_last_error_length() == need, "the getter changed the last error");
    char *exact = malloc(need);
    CHECK(upres_last_error_message(exact, need) == UPRES_OK, "exact buffer");
    CHECK(strlen(exact) + 1 == need, "length %zu vs %zu", strlen(exact) + 1, need);
    free(exact);
    printf("ok creation errors\n");
}

static void errors_of_stepping(upres_engine *e, const frame_t *f) {
    float *nan_pos = malloc(f->n * 3 * sizeof(float));
    memcpy(nan_pos, f->pos, f->n * 3 * sizeof(float));
    nan_pos[3 * 5 + 1] = NAN;
    int64_t *dup = malloc(f->n * sizeof(int64_t));
    memcpy(dup, f->ids, f->n * sizeof(int64_t));
    dup[7] = dup[3];

    EXPECT_STATUS(upres_engine_step(NULL, f->pos, NULL, NULL, NULL, f->n, 0.0f),
                  UPRES_NULL_ARGUMENT, "engine");
    EXPECT_STATUS(upres_engine_step(e, NULL, NULL, NULL, NULL, f->n, 0.0f), UPRES_NULL_ARGUMENT,
                  "positions");
    EXPECT_STATUS(upres_engine_step(e, f->pos, NULL, NULL, NULL, 0, 0.0f), UPRES_INVALID_INPUT,
                  "no particles");
    /* count * 3 overflows size_t: refused before any read. */
    EXPECT_STATUS(upres_engine_step(e, f->pos, NULL, NULL, NULL, SIZE_MAX / 2, 0.0f),
                  UPRES_INVALID_INPUT, "beyond any possible array");
    EXPECT_STATUS(upres_engine_step(e, f->pos, NULL, NULL, NULL, SIZE_MAX / 12 + 1, 0.0f),
                  UPRES_INVALID_INPUT, "beyond any possible array");
    EXPECT_STATUS(upres_engine_step(e, f->pos, NULL, NULL, NULL, SIZE_MAX / 3 + 1, 0.0f),
                  UPRES_INVALID_INPUT, "beyond any possible array");
    /* Collider counts whose byte size overflows, with valid pointers to one element. */
    upres_plane one_plane = {{0, 0, 0}, {0, 1, 0}};
    upres_sphere one_sphere = {{0, 0, 0}, 1.0f};
    upres_box one_box = {{0, 0, 0}, {1, 1, 1}};
    EXPECT_STATUS(upres_engine_set_colliders(e, &one_plane, SIZE_MAX / 8, NULL, 0, NULL, 0, NULL),
                  UPRES_INVALID_INPUT, "beyond any possible array");
    EXPECT_STATUS(upres_engine_set_colliders(e, NULL, 0, &one_sphere, SIZE_MAX / 16 + 1, NULL, 0,
                                             NULL),
                  UPRES_INVALID_INPUT, "beyond any possible array");
    EXPECT_STATUS(upres_engine_set_colliders(e, NULL, 0, NULL, 0, &one_box, SIZE_MAX / 24 + 1,
                                             NULL),
                  UPRES_INVALID_INPUT, "beyond any possible array");
    EXPECT_STATUS(upres_engine_step(e, (const float *)((const char *)f->pos + 1), NULL, NULL,
                                    NULL, f->n - 1, 0.0f),
                  UPRES_INVALID_INPUT, "aligned");
    EXPECT_STATUS(upres_engine_step(e, nan_pos, NULL, NULL, NULL, f->n, 0.0f),
                  UPRES_INVALID_INPUT, "particle 5");
    EXPECT_STATUS(upres_engine_step(e, f->pos, NULL, dup, NULL, f->n, 0.0f), UPRES_INVALID_INPUT,
                  "duplicate particle id");
    EXPECT_STATUS(upres_engine_step(e, f->pos, NULL, NULL, NULL, f->n, -1.0f),
                  UPRES_INVALID_INPUT, "frame time");
    EXPECT_STATUS(upres_engine_step(e, f->pos, NULL, NULL, NULL, f->n, NAN), UPRES_INVALID_INPUT,
                  "frame time");

    upres_plane bad_plane = {{0, 0, 0}, {0, 0, 0}};
    upres_sphere bad_sphere = {{0, 0, 0}, -1.0f};
    upres_box bad_box = {{0, 0, 0}, {1, -1, 1}};
    EXPECT_STATUS(upres_engine_set_colliders(e, &bad_plane, 1, NULL, 0, NULL, 0, NULL),
                  UPRES_INVALID_INPUT, "normal");
    EXPECT_STATUS(upres_engine_set_colliders(e, NULL, 0, &bad_sphere, 1, NULL, 0, NULL),
                  UPRES_INVALID_INPUT, "radius");
    EXPECT_STATUS(upres_engine_set_colliders(e, NULL, 0, NULL, 0, &bad_box, 1, NULL),
                  UPRES_INVALID_INPUT, "box");
    EXPECT_STATUS(upres_engine_set_colliders(e, NULL, 3, NULL, 0, NULL, 0, NULL),
                  UPRES_NULL_ARGUMENT, "planes");
    EXPECT_STATUS(upres_engine_set_colliders(NULL, NULL, 0, NULL, 0, NULL, 0, NULL),
                  UPRES_NULL_ARGUMENT, "engine");
    float vals[8] = {1, 1, 1, 1, 1, 1, 1, 1};
    upres_sdf_grid g = {{0, 0, 0}, 0.1f, {2, 2, 2}, NULL};
    EXPECT_STATUS(upres_engine_set_colliders(e, NULL, 0, NULL, 0, NULL, 0, &g),
                  UPRES_NULL_ARGUMENT, "grid.values");
    g.values = vals;
    g.dims[0] = SIZE_MAX / 2;
    EXPECT_STATUS(upres_engine_set_colliders(e, NULL, 0, NULL, 0, NULL, 0, &g),
                  UPRES_INVALID_INPUT, "overflow");
    g.dims[0] = 1;
    EXPECT_STATUS(upres_engine_set_colliders(e, NULL, 0, NULL, 0, NULL, 0, &g),
                  UPRES_INVALID_INPUT, "2 samples");
    g.dims[0] = 2;
    g.voxel_size = 0.0f;
    EXPECT_STATUS(upres_engine_set_colliders(e, NULL, 0, NULL, 0, NULL, 0, &g),
                  UPRES_INVALID_INPUT, "voxel");
    g.voxel_size = 0.1f;
    vals[3] = INFINITY;
    EXPECT_STATUS(upres_engine_set_colliders(e, NULL, 0, NULL, 0, NULL, 0, &g),
                  UPRES_INVALID_INPUT, "not finite");
    free(nan_pos);
    free(dup);
    printf("ok step and collider errors\n");
}

static void errors_of_output(const upres_engine *e) {
    size_t n = 0;
    OK(upres_engine_point_count(e, &n));
    CHECK(n > 0, "surface expected");
    float *buf = malloc(3 * n * sizeof(float));
    buf[0] = 12345.0f;
    EXPECT_STATUS(upres_engine_copy_attribute(e, UPRES_ATTRIBUTE_NORMAL, buf, 3 * n - 1),
                  UPRES_BUFFER_TOO_SMALL, "needed");
    CHECK(buf[0] == 12345.0f, "buffer written on failure");
    EXPECT_STATUS(upres_engine_copy_attribute(e, 99, buf, 3 * n), UPRES_INVALID_INPUT,
                  "unknown attribute");
    CHECK(upres_attribute_components(99) == 0 &&
              upres_attribute_components(UPRES_ATTRIBUTE_REST) == 3 &&
              upres_attribute_components(UPRES_ATTRIBUTE_AMP) == 1,
          "components");
    EXPECT_STATUS(upres_engine_copy_attribute(e, UPRES_ATTRIBUTE_WAVE, NULL, n),
                  UPRES_NULL_ARGUMENT, "out");
    EXPECT_STATUS(upres_engine_copy_attribute(NULL, UPRES_ATTRIBUTE_WAVE, buf, n),
                  UPRES_NULL_ARGUMENT, "engine");
    uint64_t ids[4];
    EXPECT_STATUS(upres_engine_copy_ids(e, ids, 4), UPRES_BUFFER_TOO_SMALL, "needed");
    EXPECT_STATUS(upres_engine_point_count(e, NULL), UPRES_NULL_ARGUMENT, "out");
    EXPECT_STATUS(upres_engine_point_count(NULL, &n), UPRES_NULL_ARGUMENT, "engine");
    EXPECT_STATUS(upres_engine_stats(e, NULL), UPRES_NULL_ARGUMENT, "out");
    upres_qa qa;
    float bad[3] = {0.0f, NAN, 0.0f};
    EXPECT_STATUS(upres_engine_qa(e, bad, 1, &qa), UPRES_INVALID_INPUT, "non-finite");
    EXPECT_STATUS(upres_engine_qa(e, bad, 0, &qa), UPRES_INVALID_INPUT, "no particles");
    EXPECT_STATUS(upres_engine_qa(e, NULL, 5, &qa), UPRES_NULL_ARGUMENT, "positions");
    EXPECT_STATUS(upres_engine_qa(e, bad, 1, NULL), UPRES_NULL_ARGUMENT, "out");
    free(buf);
    printf("ok output errors\n");
}

/* Colliders: a floor plane, a sphere and a box beside the ball, and an SDF grid of a second
 * floor (all below or beside the liquid). Not part of checkpoints: set on every engine. */
static void set_scene_colliders(upres_engine *e) {
    upres_plane floor = {{0.0f, -0.6f, 0.0f}, {0.0f, 2.0f, 0.0f}};
    upres_sphere sph = {{0.55f, 0.0f, 0.0f}, 0.2f};
    upres_box box = {{-0.9f, -0.3f, -0.3f}, {-0.45f, 0.3f, 0.3f}};
    size_t gd = 12;
    float *vals = malloc(gd * gd * gd * sizeof(float));
    for (size_t z = 0; z < gd; z++)
        for (size_t y = 0; y < gd; y++)
            for (size_t x = 0; x < gd; x++)
                vals[x + gd * (y + gd * z)] = (-0.8f + 0.1f * (float)y) + 0.7f; /* above y = -0.7 */
    upres_sdf_grid grid = {{-0.6f, -0.8f, -0.6f}, 0.1f, {gd, gd, gd}, vals};
    OK(upres_engine_set_colliders(e, &floor, 1, &sph, 1, &box, 1, &grid));
    free(vals); /* copied by the library */
}

static void checkpoints(upres_engine *e, const frame_t *next, const char *dir) {
    char path[4096];
    snprintf(path, sizeof path, "%s/state.upst", dir);
    upres_engine *sentinel = (upres_engine *)(uintptr_t)0x1;
    upres_engine *from_file = sentinel, *from_bytes = sentinel;

    OK(upres_engine_save_file(e, path));
    size_t size = 0, written = 0;
    OK(upres_engine_state_size(e, &size));
    CHECK(size > 100, "state size %zu", size);
    uint8_t *bytes = malloc(size);
    EXPECT_STATUS(upres_engine_save_bytes(e, bytes, size - 1, &written), UPRES_BUFFER_TOO_SMALL,
                  "needed");
    CHECK(written == 0, "out_written written on failure");
    EXPECT_STATUS(upres_engine_save_bytes(e, bytes, size, NULL), UPRES_NULL_ARGUMENT,
                  "out_written");
    OK(upres_engine_save_bytes(e, bytes, size, &written));
    CHECK(written == size, "wrote %zu of %zu", written, size);

    /* Damaged and missing checkpoints. */
    EXPECT_STATUS(upres_engine_load_bytes(bytes, size - 1, &from_bytes), UPRES_STATE, "");
    uint8_t saved = bytes[size / 2];
    bytes[size / 2] ^= 0x5a;
    EXPECT_STATUS(upres_engine_load_bytes(bytes, size, &from_bytes), UPRES_STATE, "checksum");
    bytes[size / 2] = saved;
    EXPECT_STATUS(upres_engine_load_bytes((const uint8_t *)"garbage!garbage!", 16, &from_bytes),
                  UPRES_STATE, "not an upres checkpoint");
    EXPECT_STATUS(upres_engine_load_bytes(NULL, 10, &from_bytes), UPRES_NULL_ARGUMENT, "buf");
    char missing[4096];
    snprintf(missing, sizeof missing, "%s/no/such/state.upst", dir);
    EXPECT_STATUS(upres_engine_load_file(missing, &from_file), UPRES_IO, "no/such/state.upst");
    EXPECT_STATUS(upres_engine_save_file(e, dir), UPRES_IO, "directory");
    EXPECT_STATUS(upres_engine_load_file(NULL, &from_file), UPRES_NULL_ARGUMENT, "path");
    EXPECT_STATUS(upres_engine_load_file(path, NULL), UPRES_NULL_ARGUMENT, "out");
    CHECK(from_file == sentinel && from_bytes == sentinel, "out written on failure");

    OK(upres_engine_load_file(path, &from_file));
    OK(upres_engine_load_bytes(bytes, size, &from_bytes));
    free(bytes);
    set_scene_colliders(from_file);
    set_scene_colliders(from_bytes);

    /* The restored engines continue exactly like the original. */
    upres_engine *all[3] = {e, from_file, from_bytes};
    surface_t s[3];
    for (int k = 0; k < 3; k++) {
        OK(upres_engine_step(all[k], next->pos, next->vel, next->ids, NULL, next->n, 0.0f));
        s[k] = copy_surface(all[k]);
    }
    CHECK(same_surface(&s[0], &s[1]), "file checkpoint continues differently");
    CHECK(same_surface(&s[0], &s[2]), "byte checkpoint continues differently");
    for (int k = 0; k < 3; k++) free_surface(&s[k]);
    upres_engine_free(from_file);
    upres_engine_free(from_bytes);
    printf("ok checkpoints (%zu bytes)\n", size);
}

static int scene(const char *dir) {
    const float lc = 0.1f;
    const int frames = 5;
    versions();
    errors_of_creation();

    upres_engine *e = new_engine(lc);
    set_scene_colliders(e);

    frame_t f0 = ball(lc, 0.35f, 0.0f, -0.5f);
    printf("particles %zu\n", f0.n);
    errors_of_stepping(e, &f0);

    size_t prev = 0;
    for (int k = 0; k < frames; k++) {
        frame_t f = ball(lc, 0.35f, -0.5f * (float)k / 24.0f, -0.5f);
        /* Frame 0 and 1 with every attribute; frame 2 without ids (matched by velocities),
         * frame 3 with a mask, frame 4 with an explicit dt. */
        const int64_t *ids = k == 2 ? NULL : f.ids;
        float *mask = NULL;
        if (k == 3) {
            mask = malloc(f.n * sizeof(float));
            for (size_t i = 0; i < f.n; i++) mask[i] = f.pos[3 * i] > 0.0f ? 1.0f : 0.0f;
        }
        OK(upres_engine_step(e, f.pos, f.vel, ids, mask, f.n, k == 4 ? 1.0f / 24.0f : 0.0f));
        free(mask);
        upres_stats st;
        OK(upres_engine_stats(e, &st));
        surface_t s = copy_surface(e);
        CHECK(st.surface_points == s.n && st.coarse_particles == f.n, "stats counts");
        CHECK(st.frames_done == (uint64_t)k + 1, "frames_done %llu",
              (unsigned long long)st.frames_done);
        CHECK(st.initialized == (k == 0), "initialized flag on frame %d", k);
        CHECK(fabs(st.time - (k + 1) / 24.0) < 1e-6, "time %g", st.time);
        check_surface(&s, lc);
        /* The quality measures: the resting ball's points sit in the band, off the
         * particles, with no point at a clamp. */
        upres_qa qa;
        OK(upres_engine_qa(e, f.pos, f.n, &qa));
        CHECK(qa.points == s.n, "qa points %llu vs %zu", (unsigned long long)qa.points, s.n);
        CHECK(qa.coarse_distance.p50 > 0.4f && qa.coarse_distance.p50 < 1.5f &&
                  qa.closer_than_0_4 <= 0.01 && qa.farther_than_1_5 == 0.0,
              "frame %d: median distance %g, %g closer than 0.4, %g farther than 1.5", k,
              (double)qa.coarse_distance.p50, qa.closer_than_0_4, qa.farther_than_1_5);
        CHECK(qa.spacing_mean_lf > 0.5f && qa.spacing_mean_lf < 2.0f && qa.at_wave_clamp == 0.0,
              "frame %d: spacing %g λf, %g at the clamp", k, (double)qa.spacing_mean_lf,
              qa.at_wave_clamp);
        CHECK(qa.patch_offset >= 0.0f && qa.patch_offset < 0.25f, "frame %d: patch offset %g", k,
              (double)qa.patch_offset);
        if (k > 0)
            CHECK(s.n > prev / 2 && s.n < prev * 2, "count jumped from %zu to %zu", prev, s.n);
        printf("frame %d points %zu substeps %u\n", k, s.n, st.substeps);
        prev = s.n;
        free_surface(&s);
        free_frame(&f);
    }
    errors_of_output(e);
    /* After all those errors the engine still steps normally. */
    frame_t next = ball(lc, 0.35f, -0.5f * (float)frames / 24.0f, -0.5f);
    checkpoints(e, &next, dir);
    /* Removing the colliders is allowed. */
    OK(upres_engine_set_colliders(e, NULL, 0, NULL, 0, NULL, 0, NULL));
    free_frame(&next);
    free_frame(&f0);
    upres_engine_free(e);
    printf("ok scene\n");
    return failures;
}

static int panic_test(void) {
    const float lc = 0.1f;
    upres_engine *e = new_engine(lc);
    upres_engine *other = new_engine(lc);
    frame_t f = ball(lc, 0.3f, 0.0f, 0.0f);
    OK(upres_engine_step(e, f.pos, f.vel, f.ids, NULL, f.n, 0.0f));
    OK(upres_engine_step(other, f.pos, f.vel, f.ids, NULL, f.n, 0.0f));

    CHECK(setenv(UPRES_TEST_PANIC_ENV, "1", 1) == 0, "setenv");
    EXPECT_STATUS(upres_engine_step(e, f.pos, f.vel, f.ids, NULL, f.n, 0.0f), UPRES_PANIC,
                  "test-only panic hook");
    printf("panic message: %s\n", last_error());
    /* Twice: the library (and its thread pool) survive repeated panics. */
    EXPECT_STATUS(upres_engine_step(e, f.pos, f.vel, f.ids, NULL, f.n, 0.0f), UPRES_PANIC,
                  "internal error (panic)");
    CHECK(unsetenv(UPRES_TEST_PANIC_ENV) == 0, "unsetenv");

    /* The engine was reset: empty surface, then a fresh start. */
    size_t n = 1;
    OK(upres_engine_point_count(e, &n));
    CHECK(n == 0, "surface after a panic: %zu points", n);
    OK(upres_engine_step(e, f.pos, f.vel, f.ids, NULL, f.n, 0.0f));
    upres_stats st;
    OK(upres_engine_stats(e, &st));
    CHECK(st.initialized == 1 && st.surface_points > 100, "restart after the panic");
    /* The other engine never noticed. */
    OK(upres_engine_step(other, f.pos, f.vel, f.ids, NULL, f.n, 0.0f));
    OK(upres_engine_stats(other, &st));
    CHECK(st.frames_done == 2 && st.initialized == 0, "the other engine was disturbed");
    upres_engine_free(e);
    upres_engine_free(other);
    free_frame(&f);
    printf("ok panic\n");
    return 0;
}

/* xorshift64*: the damaged checkpoints are the same on every run. */
static uint64_t rng = 0x243f6a8885a308d3ULL;
static uint64_t rnd(void) {
    rng ^= rng >> 12;
    rng ^= rng << 25;
    rng ^= rng >> 27;
    return rng * 0x2545f4914f6cdd1dULL;
}

/* Steps `e` over `frames` frames of a falling ball (from frame `first`). */
static void step_ball(upres_engine *e, float lc, int first, int frames) {
    for (int k = first; k < first + frames; k++) {
        frame_t f = ball(lc, 0.35f, -0.5f * (float)k / 24.0f, -0.5f);
        OK(upres_engine_step(e, f.pos, f.vel, f.ids, NULL, f.n, 0.0f));
        free_frame(&f);
    }
}

static uint8_t *state_bytes(const upres_engine *e, size_t *size) {
    OK(upres_engine_state_size(e, size));
    uint8_t *b = malloc(*size);
    size_t written = 0;
    OK(upres_engine_save_bytes(e, b, *size, &written));
    CHECK(written == *size, "wrote %zu of %zu", written, *size);
    return b;
}

static void write_bytes(const char *path, const uint8_t *b, size_t n) {
    FILE *f = fopen(path, "wb");
    CHECK(f != NULL, "cannot create %s", path);
    CHECK(fwrite(b, 1, n, f) == n, "short write to %s", path);
    CHECK(fclose(f) == 0, "close %s", path);
}

static void damaged_states(const uint8_t *good, size_t size, const char *dir) {
    char path[4096];
    snprintf(path, sizeof path, "%s/damaged.upst", dir);
    uint8_t *b = malloc(size);
    int truncated = 0, edited = 0;
    for (int k = 0; k < 200; k++) {
        memcpy(b, good, size);
        size_t len = size;
        if (k % 2 == 0) {
            len = (size_t)(rnd() % size); /* 0 .. size - 1 bytes kept */
            truncated++;
        } else {
            /* 1 to 8 bytes changed (each to a different value), anywhere. */
            int n = 1 + (int)(rnd() % 8);
            for (int i = 0; i < n; i++) {
                size_t at = (size_t)(rnd() % size);
                b[at] ^= (uint8_t)(1 + rnd() % 255);
            }
            if (memcmp(b, good, size) == 0) b[size / 3] ^= 0x01;
            edited++;
        }
        /* malloc'ed copies of exactly `len` bytes: a read past the end is an ASan error. */
        uint8_t *exact = malloc(len ? len : 1);
        memcpy(exact, b, len);
        upres_engine *sentinel = (upres_engine *)(uintptr_t)0x1, *e = sentinel;
        EXPECT_STATUS(upres_engine_load_bytes(exact, len, &e), UPRES_STATE, "");
        CHECK(e == sentinel, "case %d: out written on failure", k);
        free(exact);
        if (k % 10 == 0) {
            write_bytes(path, b, len);
            EXPECT_STATUS(upres_engine_load_file(path, &e), UPRES_STATE, "");
            CHECK(e == sentinel, "case %d: out written on failure", k);
        }
        upres_engine_free(NULL);
    }
    free(b);
    printf("ok damaged checkpoints (%d truncated, %d edited, all refused)\n", truncated, edited);
}

static int states(const char *dir) {
    const float lc = 0.1f;
    /* The checkpoint's engine: upres factor 3 (new_engine). */
    upres_engine *a = new_engine(lc);
    step_ball(a, lc, 0, 3);
    size_t size = 0;
    uint8_t *blob = state_bytes(a, &size);
    damaged_states(blob, size, dir);

    /* The host had an engine with other parameters (factor 4, other seeding); it loads the
     * checkpoint in its place: the loaded engine continues like the one that saved it. */
    upres_params p;
    OK(upres_params_default(&p));
    p.lambda_c = lc;
    p.seed_amplitude = 0.05f;
    upres_engine *host = NULL;
    OK(upres_engine_new(&p, &host));
    step_ball(host, lc, 0, 3);
    upres_engine *other = host;
    OK(upres_engine_load_bytes(blob, size, &host));
    CHECK(host != other, "load_bytes returned the old handle");
    step_ball(a, lc, 3, 1);
    step_ball(host, lc, 3, 1);
    step_ball(other, lc, 3, 1);
    surface_t sa = copy_surface(a), sh = copy_surface(host), so = copy_surface(other);
    CHECK(same_surface(&sa, &sh), "the loaded engine does not continue the saved one");
    CHECK(!same_surface(&sa, &so), "the two parameter sets give the same surface");
    upres_stats st;
    OK(upres_engine_stats(host, &st));
    CHECK(st.frames_done == 4, "frames_done %llu", (unsigned long long)st.frames_done);
    free_surface(&sa);
    free_surface(&sh);
    free_surface(&so);
    upres_engine_free(other);
    printf("ok checkpoint of other parameters\n");

    /* Frees after errors: a refused step, refused colliders, a refused copy; a panic is in
     * `capi_test panic`. */
    frame_t f = ball(lc, 0.35f, 0.0f, -0.5f);
    EXPECT_STATUS(upres_engine_step(host, f.pos, NULL, NULL, NULL, f.n, -1.0f),
                  UPRES_INVALID_INPUT, "frame time");
    upres_engine_free(host);
    upres_sphere bad = {{0, 0, 0}, -1.0f};
    EXPECT_STATUS(upres_engine_set_colliders(a, NULL, 0, &bad, 1, NULL, 0, NULL),
                  UPRES_INVALID_INPUT, "radius");
    float one[1];
    EXPECT_STATUS(upres_engine_copy_attribute(a, UPRES_ATTRIBUTE_POSITION, one, 1),
                  UPRES_BUFFER_TOO_SMALL, "needed");
    upres_engine_free(a);
    upres_engine *fresh = NULL;
    OK(upres_engine_new_from_json("{\"lambda_c\": 0.1}", &fresh));
    EXPECT_STATUS(upres_engine_step(fresh, f.pos, NULL, NULL, NULL, 0, 0.0f), UPRES_INVALID_INPUT,
                  "no particles");
    upres_engine_free(fresh);
    free_frame(&f);
    free(blob);
    printf("ok free after errors\n");
    return 0;
}

/* One engine's run for the two-thread test: its parameters and the surfaces of each frame. */
typedef struct {
    float upres_factor;
    float seed_amplitude;
    int frames;
    surface_t *out;
    int status;
} job_t;

static void *run_job(void *arg) {
    job_t *j = arg;
    const float lc = 0.1f;
    upres_params p;
    OK(upres_params_default(&p));
    p.lambda_c = lc;
    p.upres_factor = j->upres_factor;
    p.seed_amplitude = j->seed_amplitude;
    upres_engine *e = NULL;
    OK(upres_engine_new(&p, &e));
    for (int k = 0; k < j->frames; k++) {
        step_ball(e, lc, k, 1);
        j->out[k] = copy_surface(e);
    }
    upres_engine_free(e);
    j->status = 0;
    return NULL;
}

static int threads(void) {
    enum { FRAMES = 4 };
    surface_t par[2][FRAMES], seq[2][FRAMES];
    job_t jobs[2] = {{3.0f, 0.125f, FRAMES, par[0], 1}, {4.0f, 0.05f, FRAMES, par[1], 1}};
    pthread_t t[2];
    for (int i = 0; i < 2; i++) CHECK(pthread_create(&t[i], NULL, run_job, &jobs[i]) == 0, "thread");
    for (int i = 0; i < 2; i++) CHECK(pthread_join(t[i], NULL) == 0, "join");
    CHECK(jobs[0].status == 0 && jobs[1].status == 0, "a thread failed");
    for (int i = 0; i < 2; i++) {
        job_t j = jobs[i];
        j.out = seq[i];
        run_job(&j);
    }
    for (int i = 0; i < 2; i++)
        for (int k = 0; k < FRAMES; k++) {
            CHECK(par[i][k].n > 100, "engine %d frame %d: %zu points", i, k, par[i][k].n);
            CHECK(same_surface(&par[i][k], &seq[i][k]),
                  "engine %d frame %d: two threads at once differ from one after the other", i,
                  k);
        }
    CHECK(!same_surface(&par[0][FRAMES - 1], &par[1][FRAMES - 1]), "the engines are alike");
    printf("ok two engines in two threads (%d frames each, %zu and %zu points)\n", FRAMES,
           par[0][FRAMES - 1].n, par[1][FRAMES - 1].n);
    for (int i = 0; i < 2; i++)
        for (int k = 0; k < FRAMES; k++) {
            free_surface(&par[i][k]);
            free_surface(&seq[i][k]);
        }
    return 0;
}

int main(int argc, char **argv) {
    setvbuf(stdout, NULL, _IONBF, 0);
    if (argc == 3 && strcmp(argv[1], "scene") == 0) return scene(argv[2]);
    if (argc == 2 && strcmp(argv[1], "panic") == 0) return panic_test();
    if (argc == 3 && strcmp(argv[1], "states") == 0) return states(argv[2]);
    if (argc == 2 && strcmp(argv[1], "threads") == 0) return threads();
    fprintf(stderr, "usage: %s scene DIR | panic | states DIR | threads\n", argv[0]);
    return 2;
}
