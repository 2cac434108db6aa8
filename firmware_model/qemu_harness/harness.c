/**
 * @file harness.c
 *
 * @brief Runs a generated controller step on test vectors read from a host file and writes every output and
 *        the whole controller state back to a host file, all through ARM semihosting.  One harness for both
 *        controllers: the fixed-gain suspension_ctrl_* by default, the speed-scheduled suspension_sched_*
 *        when compiled with -DHARNESS_SCHEDULED (the speed then travels as one more input word).
 *
 * Input  (`vectors.bin` in qemu's working directory, little-endian):
 *   header  uint32 magic HARNESS_MAGIC, uint32 n_in (must equal HARNESS_N_WORDS: SUSPENSION_CTRL_N_IN, or
 *           SUSPENSION_SCHED_N_IN + 1 scheduled), uint32 n_records, uint32 reserved (0)
 *   record  uint32 op, int32 in[n_in] (scheduled: in[SUSPENSION_SCHED_N_IN], then int32 speed, the raw
 *           VehicleSpeed 0 .. 65535)
 *           op HARNESS_OP_STEP:      the step on the running state (scheduled: at the record's speed)
 *           op HARNESS_OP_INIT_STEP: init, then the step (a new sequence)
 *           op HARNESS_OP_FAIL_SAFE: the fail-safe call (in[] unused)
 * Output (`results.bin`): per record 20 bytes
 *           int16 force[2] (returned), int16 state.force[2], int32 state.eta[2] (0 without preview),
 *           uint8 returned mode, uint8 state.mode, uint16 0
 * Exit status (semihosting SYS_EXIT_EXTENDED): 0 success, HARNESS_E_* otherwise.
 */

#include <stdint.h>

#include "semihost.h"

#ifdef HARNESS_SCHEDULED
#include "suspension_sched.h"
#define HARNESS_N_IN ((uint32_t)SUSPENSION_SCHED_N_IN)
#define HARNESS_N_WORDS (HARNESS_N_IN + 1u)
#define HARNESS_N_ETA SUSPENSION_SCHED_N_ETA
#define HARNESS_N_FORCE SUSPENSION_SCHED_N_FORCE
typedef suspension_sched_state_t harness_state_t;
#define harness_init suspension_sched_init
#define harness_fail_safe suspension_sched_fail_safe
#else
#include "suspension_ctrl.h"
#define HARNESS_N_IN ((uint32_t)SUSPENSION_CTRL_N_IN)
#define HARNESS_N_WORDS HARNESS_N_IN
#define HARNESS_N_ETA SUSPENSION_CTRL_N_ETA
#define HARNESS_N_FORCE SUSPENSION_CTRL_N_FORCE
typedef suspension_ctrl_state_t harness_state_t;
#define harness_init suspension_ctrl_init
#define harness_fail_safe suspension_ctrl_fail_safe
#endif

#define HARNESS_MAGIC (0x49565153u) /* "SQVI" */
#define HARNESS_OP_STEP (0u)
#define HARNESS_OP_INIT_STEP (1u)
#define HARNESS_OP_FAIL_SAFE (2u)

#define HARNESS_E_OPEN_IN (2)
#define HARNESS_E_HEADER (3)
#define HARNESS_E_READ (4)
#define HARNESS_E_OPEN_OUT (5)
#define HARNESS_E_WRITE (6)
#define HARNESS_E_N_IN (7)
#define HARNESS_E_OP (8)

#define HARNESS_CHUNK (512u)
#define HARNESS_REC_IN_WORDS (1u + HARNESS_N_WORDS)
#define HARNESS_REC_OUT_BYTES (20u)

static uint32_t in_buf[HARNESS_CHUNK * HARNESS_REC_IN_WORDS];
static uint8_t out_buf[HARNESS_CHUNK * HARNESS_REC_OUT_BYTES];
static harness_state_t harness_state;

static int32_t host_open(const char *path, uint32_t len, uint32_t mode)
{
    const uint32_t block[3] = { (uint32_t)(uintptr_t)path, mode, len };

    return semihost_call(SEMIHOST_SYS_OPEN, block);
}

static int32_t host_xfer(uint32_t op, int32_t handle, void *buf, uint32_t len)
{
    const uint32_t block[3] = { (uint32_t)handle, (uint32_t)(uintptr_t)buf, len };

    return semihost_call(op, block); /* bytes NOT transferred */
}

static void put16(uint8_t *p, int32_t v)
{
    const uint32_t u = (uint32_t)v;

    p[0] = (uint8_t)(u & 0xFFu);
    p[1] = (uint8_t)((u >> 8) & 0xFFu);
}

static void put32(uint8_t *p, int32_t v)
{
    const uint32_t u = (uint32_t)v;

    p[0] = (uint8_t)(u & 0xFFu);
    p[1] = (uint8_t)((u >> 8) & 0xFFu);
    p[2] = (uint8_t)((u >> 16) & 0xFFu);
    p[3] = (uint8_t)((u >> 24) & 0xFFu);
}

/* the step on harness_state with the record's inputs (rec[1..]; scheduled: and its speed word) */
static uint8_t harness_step(const uint32_t *rec, int16_t force[HARNESS_N_FORCE])
{
    const int32_t *in = (const int32_t *)(const void *)&rec[1];

#ifdef HARNESS_SCHEDULED
    return suspension_sched_step(&harness_state, in, (uint16_t)(rec[1u + HARNESS_N_IN] & 0xFFFFu), force);
#else
    return suspension_ctrl_step(&harness_state, in, force);
#endif
}

static int run_one(const uint32_t *rec, uint8_t *out)
{
    int16_t force[HARNESS_N_FORCE] = { 0, 0 };
    uint8_t mode;
    int i;

    switch (rec[0]) {
    case HARNESS_OP_INIT_STEP:
        harness_init(&harness_state);
        mode = harness_step(rec, force);
        break;
    case HARNESS_OP_STEP:
        mode = harness_step(rec, force);
        break;
    case HARNESS_OP_FAIL_SAFE:
        mode = harness_fail_safe(&harness_state, force);
        break;
    default:
        return HARNESS_E_OP;
    }
    put16(&out[0], force[0]);
    put16(&out[2], force[1]);
    put16(&out[4], harness_state.force[0]);
    put16(&out[6], harness_state.force[1]);
    for (i = 0; i < 2; i++) {
#if HARNESS_N_ETA > 0
        put32(&out[8 + 4 * i], i < HARNESS_N_ETA ? harness_state.eta[i] : 0);
#else
        put32(&out[8 + 4 * i], 0);
#endif
    }
    out[16] = mode;
    out[17] = harness_state.mode;
    out[18] = 0u;
    out[19] = 0u;
    return 0;
}

int main(void)
{
    static const char in_name[] = "vectors.bin";
    static const char out_name[] = "results.bin";
    uint32_t header[4];
    uint32_t done = 0u;
    int32_t fin;
    int32_t fout;

    harness_init(&harness_state);
    fin = host_open(in_name, (uint32_t)(sizeof in_name - 1u), SEMIHOST_OPEN_RB);
    if (fin < 0) {
        return HARNESS_E_OPEN_IN;
    }
    if (host_xfer(SEMIHOST_SYS_READ, fin, header, (uint32_t)sizeof header) != 0 || header[0] != HARNESS_MAGIC) {
        return HARNESS_E_HEADER;
    }
    if (header[1] != HARNESS_N_WORDS) {
        return HARNESS_E_N_IN;
    }
    fout = host_open(out_name, (uint32_t)(sizeof out_name - 1u), SEMIHOST_OPEN_WB);
    if (fout < 0) {
        return HARNESS_E_OPEN_OUT;
    }
    while (done < header[2]) {
        const uint32_t left = header[2] - done;
        const uint32_t n = left < HARNESS_CHUNK ? left : HARNESS_CHUNK;
        uint32_t k;

        if (host_xfer(SEMIHOST_SYS_READ, fin, in_buf, n * HARNESS_REC_IN_WORDS * 4u) != 0) {
            return HARNESS_E_READ;
        }
        for (k = 0u; k < n; k++) {
            const int err = run_one(&in_buf[k * HARNESS_REC_IN_WORDS], &out_buf[k * HARNESS_REC_OUT_BYTES]);

            if (err != 0) {
                return err;
            }
        }
        if (host_xfer(SEMIHOST_SYS_WRITE, fout, out_buf, n * HARNESS_REC_OUT_BYTES) != 0) {
            return HARNESS_E_WRITE;
        }
        done += n;
    }
    (void)host_xfer(SEMIHOST_SYS_CLOSE, fin, 0, 0u);
    (void)host_xfer(SEMIHOST_SYS_CLOSE, fout, 0, 0u);
    semihost_write0("harness: done\n");
    return 0;
}
