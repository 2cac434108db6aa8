/*
 * lockstep.c -- the compiled lockstep HIL engine (loaded with ctypes by hil/fastlock.py).
 *
 * The step loop of hil.runner's lockstep mode (hil.drive.lockstep, hil.nodes.PlantNode.emit/receive/_handle,
 * the firmware node's step, hil.injector.FaultInjector's frame faults) for n steps, in C:
 *
 *   per step k (t = k Ts):
 *     1. plant sample (plant_core_sample through a function pointer, on the CPlantEmulator's handle);
 *     2. PlantStatus (every status_period-th step) and PlantSensors encoded as can_bus.codec does:
 *        range-checked against the DBC [minimum, maximum], physical -> raw by
 *        round-half-even((v - offset) / scale), packed by cantools' generated code (suspension_can.c,
 *        node Plant, compiled into this library), E2E profile 2 (alive counter, CRC-8H2F over
 *        bytes 1 .. n-1 and DataIDList[counter]); scales, offsets and data IDs come from Python (the DBC);
 *     3. the precomputed fault fates (hil.fates.precompute_fates): frame dropped, one bit flipped
 *        (CRC error), the last clean sensor frame repeated, an out-of-range value re-protected with
 *        the same counter, babbling frames (ID babble_id) before the plant's own, PlantStatus lost;
 *     4. the firmware restart (status snapshot, then suspension_fw_reset) and suspension_fw_tick on
 *        what the firmware's bus received this step (babble frames, PlantStatus, PlantSensors);
 *     5. FaultInjector.filter_commands' rule on the tick's frames (cmdloss draw, babble bus budget);
 *     6. the plant node's receive: babble frames counted foreign, CtrlStatus CRC-checked and kept,
 *        ActuatorCmd checked by the plant's own E2E monitor (profile 2, no timeout), unpacked by
 *        cantools' code, range-checked and converted as the codec does, and
 *        registered with plant_core_command at its arrival time (precomputed from the delay
 *        schedule); a bad or lost command keeps the last setpoint;
 *     7. plant_core_advance; the row of the signal buffer (t, x, road velocity, u_cmd, u_applied,
 *        tau, saturation flags, mode);
 *     8. optionally, the CAN log into a caller-owned buffer: either (log_on = LS_LOG_ASC) the lines of
 *        hil.outputs.CanLog (the ASC CAN FD lines, layouts from Python, times relative to the first
 *        frame; the very first frame is handed back to Python, which writes it through python-can's
 *        ASCWriter: the file header, dated by the run's wall clock, and the start time), or
 *        (log_on = LS_LOG_FRAMES) one fixed-size record per frame (ls_logrec_t: time, kind, length,
 *        data) that Python hands to python-can's BLF or candump-log writer.
 *
 * ls_run() runs up to a given step and returns early when the log buffer could not take another
 * step; errors are negative return codes with the details in ls_result_t.  No allocation after
 * ls_new(), nothing printed.  C99, libc, the Linux SocketCAN headers and the generated suspension_can.h.
 *
 * Split over SocketCAN (can_fd >= 0): step 4 is not a call but the bus.  The plant writes what the
 * firmware's bus holds (PlantStatus, PlantSensors) to its raw CAN socket and blocks until the
 * ActuatorCmd of the step arrives (CtrlStatus, sent before it, is taken on the way); ls_serve() is
 * the other end, in the firmware's own process: it collects frames up to the PlantSensors of a
 * step, calls suspension_fw_tick on them and writes the tick's frames, CtrlStatus first.  The two
 * processes share nothing but the frames.  No fault injection there (hil.runner's rule too).
 */

#define _POSIX_C_SOURCE 200112L

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>
#include <linux/can.h>

#include "suspension_can.h"   /* cantools' C of the DBC for node Plant (hil.engine.build_library) */

#define LS_MAXSIG 16
#define LS_MAXDATA 64
#define LS_MAXBABBLE 256
#define LS_NLAYOUT 5
#define LS_NCOL 18
#define LS_VERSION 1

/* CAN log modes (ls_config_t.log_on) */
#define LS_LOG_OFF 0
#define LS_LOG_ASC 1        /* ASC lines */
#define LS_LOG_FRAMES 2     /* ls_logrec_t records */

/* frame kinds (CAN log layouts, first-frame report) */
#define LS_K_PSTATUS 0
#define LS_K_SENSORS 1
#define LS_K_BABBLE 2
#define LS_K_CSTATUS 3
#define LS_K_CMD 4

/* hil.fates FATE_* */
#define FATE_OK 0
#define FATE_MISSING 1
#define FATE_CRC 2
#define FATE_REPEATED 3
#define FATE_OUT_OF_RANGE 4

/* errors */
#define LS_ERR_PLANT (-1)    /* a plant_core function failed (err_rc) */
#define LS_ERR_ENCODE (-2)   /* a value outside its signal's range (err_kind, err_sig, err_value) */
#define LS_ERR_DECODE (-3)   /* an E2E-valid firmware frame with a raw value out of range (err_data) */
#define LS_ERR_FRAME (-4)    /* the firmware sent a frame of another identifier, length or flags (err_data) */
#define LS_ERR_ARGS (-5)     /* bad configuration */
#define LS_ERR_BUS (-6)      /* SocketCAN: a read or write failed or timed out (err_rc = -errno) */

typedef struct {
    uint32_t id;
    uint8_t flags;
    uint8_t len;
    uint8_t data[LS_MAXDATA];
} ls_frame_t;   /* = suspension_fw_frame_t */

typedef struct {
    double t;                /* virtual time of the frame, s */
    uint8_t kind, len;       /* LS_K_*, data bytes */
    uint8_t pad[6];
    uint8_t data[LS_MAXDATA];
} ls_logrec_t;   /* a frame of the CAN log in LS_LOG_FRAMES mode (80 bytes; hil.fastlock reads them) */

typedef int (*ls_sample_fn)(void *);
typedef int (*ls_command_fn)(void *, double, double, double, double);
typedef int (*ls_advance_fn)(void *);
typedef void (*ls_reset_fn)(void *);
typedef uint8_t (*ls_tick_fn)(void *, const ls_frame_t *, uint32_t, ls_frame_t *);
typedef void (*ls_status_fn)(const void *, void *);

/* the codec's physical <-> raw rule of one data signal (can_bus.codec.frame_layout); the bit layout and the
   ranges are cantools' (suspension_can.c) */
typedef struct {
    int32_t identity, pad;                       /* identity: scale 1 and offset 0 (integer values) */
    int64_t div;                                 /* decode: raw / div + offset when > 0 */
    double scale, offset;
} ls_conv_t;

typedef struct {
    uint32_t id;                                 /* checked against cantools' FRAME_ID, LENGTH, IS_EXTENDED */
    int32_t len, flags;
    int32_t nsig;                                /* data fields, in the codec dataclass's order */
    uint8_t data_ids[16];
    ls_conv_t conv[LS_MAXSIG];
} ls_msg_t;

typedef struct {
    int64_t n;
    double Ts;
    int32_t controlled, status_period, delay_random, max_delta_counter;
    int32_t crc_poly, crc_init, crc_xor, faults;
    /* plant */
    void *plant;
    const double *io;
    ls_sample_fn sample;
    ls_command_fn command;
    ls_advance_fn advance;
    const double *tau;        /* n: tau(k Ts) */
    const double *arrival;    /* n: arrival of step j's command, or (delay_random) the m-th command's delay */
    const double *speed_kmh;  /* n: the vehicle speed at k Ts, km/h (PlantSensors.VehicleSpeed) */
    /* firmware */
    void *fw;
    ls_tick_fn tick;
    ls_reset_fn reset;
    ls_status_fn status;
    uint32_t *restart_status; /* status_words per restart */
    int32_t status_words, restart_cap;
    /* frames */
    ls_msg_t sensors, pstatus, cmd, cstatus;
    uint32_t babble_id;
    int32_t babble_len, babble_flags, oor_sig;
    int64_t oor_raw;
    /* faults (faults != 0) */
    const uint8_t *sensor_fate, *crc_byte, *crc_mask, *status_sent, *cmd_lost, *restart;
    const uint16_t *babble_n;
    const double *cmd_budget;  /* NaN: no babble */
    double ft_cmd, ft_cstatus;
    /* outputs */
    double *rows;              /* n x LS_NCOL */
    uint8_t *cmd_fate;         /* n */
    /* CAN log */
    int32_t log_on, pad0;
    char *log_buf;
    int64_t log_cap, log_step_max;
    const char *lay_pre[LS_NLAYOUT];
    const char *lay_suf[LS_NLAYOUT];
    /* split over SocketCAN: the plant's raw CAN socket, -1 for the in-process firmware */
    int32_t can_fd, pad1;
} ls_config_t;

typedef struct {
    int64_t k, log_len, frames_logged, restarts;
    int64_t bad_cmd, foreign, cmd_lost, starved_cmd, starved_ctrl_status;
    int64_t mon_received, mon_valid, mon_crc_errors, mon_counter_jumps, mon_lost_frames, mon_repeated;
    int64_t have_ctrl_status, first_pending, first_kind, first_len, err_step;
    int64_t err_kind, err_sig, err_rc, err_len;
    double first_t, started, err_value, fw_s, total_s;
    uint8_t first_data[LS_MAXDATA], ctrl_status[LS_MAXDATA], err_data[LS_MAXDATA];
} ls_result_t;

typedef struct {
    ls_config_t c;
    ls_result_t r;
    uint8_t table[256];
    uint8_t tx_sensors, tx_pstatus;   /* the plant codec's E2E sender counters */
    uint8_t prev[LS_MAXDATA];        /* last clean sensor frame sent (repeats) */
    int mon_last;                    /* the plant's ActuatorCmd monitor: last counter, -1 none */
    double last_u0, last_u1;
    int32_t last_mode;
    int64_t n_cmd;                   /* commands registered (random delay draws used) */
    int log_started;
    double stamp_t;
    char stamp[48];
    int stamp_len;
} ls_t;

int ls_version(void) { return LS_VERSION; }
int ls_sizes(int64_t *out)
{
    out[0] = (int64_t)sizeof(ls_config_t);
    out[1] = (int64_t)sizeof(ls_result_t);
    out[2] = (int64_t)sizeof(ls_msg_t);
    out[3] = (int64_t)sizeof(ls_frame_t);
    return 4;
}

/* ------------------------------------------------------------------------------------------ E2E */
static uint8_t crc_p2(const ls_t *s, const uint8_t *data, int len, uint8_t data_id)
{
    uint8_t crc = (uint8_t)s->c.crc_init;
    int i;
    for (i = 1; i < len; i++) {
        crc = s->table[crc ^ data[i]];
    }
    return (uint8_t)(s->table[crc ^ data_id] ^ (uint8_t)s->c.crc_xor);
}

/* the counter and the CRC into a packed frame (cantools packs Crc and Counter as given: E2E is not cantools') */
static void protect(const ls_t *s, const ls_msg_t *m, uint8_t *data, uint8_t counter)
{
    data[1] = (uint8_t)((data[1] & 0xF0u) | (counter & 0x0Fu));
    data[0] = crc_p2(s, data, m->len, m->data_ids[counter & 0x0Fu]);
}

/* ------------------------------------------------------------------------------------ the frames */
/*
 * Bits and ranges are cantools' (suspension_can.h: the structures, *_pack for the frames the plant
 * sends, *_unpack for those it receives, *_is_in_range on raw values, *_is_in_phys_range on physical
 * ones).  What stays here is the codec's physical <-> raw rule, because cantools' own helpers give
 * other bits (see the notes at to_raw and from_raw), and E2E profile 2 (protect, crc_p2).
 *
 * The data fields of each frame, in the codec dataclass's order (the order of ls_msg_t.conv and of
 * the values ls_run hands over); hil.fastlock checks them against the DBC through ls_fields().
 */
#define LS_SENSOR_FIELDS(X) X(0, susp_defl_f) X(1, susp_defl_r) X(2, body_vel_f) X(3, body_vel_r) \
    X(4, tyre_defl_f) X(5, tyre_defl_r) X(6, wheel_vel_f) X(7, wheel_vel_r) X(8, road_vel_f) X(9, sample_step) \
    X(10, vehicle_speed)
#define LS_PSTATUS_FIELDS(X) X(0, step) X(1, delay_us) X(2, sat_front) X(3, sat_rear)
#define LS_CMD_FIELDS(X) X(0, force_f) X(1, force_r) X(2, mode)
#define LS_CSTATUS_FIELDS(X) X(0, mode) X(1, crc_errors) X(2, counter_jumps) X(3, repeated_counters) \
    X(4, timeouts) X(5, out_of_range)

#define LS_COUNT(i, field) + 1
#define LS_NAME(i, field) "," #field
#define LS_NSENSOR (0 LS_SENSOR_FIELDS(LS_COUNT))
#define LS_NPSTATUS (0 LS_PSTATUS_FIELDS(LS_COUNT))
#define LS_NCMD (0 LS_CMD_FIELDS(LS_COUNT))
#define LS_NCSTATUS (0 LS_CSTATUS_FIELDS(LS_COUNT))

#if SUSPENSION_PLANT_SENSORS_LENGTH > LS_MAXDATA || SUSPENSION_PLANT_STATUS_LENGTH > LS_MAXDATA \
    || SUSPENSION_ACTUATOR_CMD_LENGTH > LS_MAXDATA || SUSPENSION_CTRL_STATUS_LENGTH > LS_MAXDATA
#error "a DBC frame is longer than LS_MAXDATA"
#endif
#if SUSPENSION_PLANT_SENSORS_LENGTH < 2 || SUSPENSION_PLANT_STATUS_LENGTH < 2 || SUSPENSION_ACTUATOR_CMD_LENGTH < 2 \
    || SUSPENSION_CTRL_STATUS_LENGTH < 2
#error "a DBC frame is too short for E2E profile 2 (CRC and counter)"
#endif

/* the cantools field names of frame kind LS_K_* (none for babble), comma-separated: for hil.fastlock's check */
const char *ls_fields(int kind)
{
    switch (kind) {
    case LS_K_SENSORS:
        return &(LS_SENSOR_FIELDS(LS_NAME))[1];
    case LS_K_PSTATUS:
        return &(LS_PSTATUS_FIELDS(LS_NAME))[1];
    case LS_K_CMD:
        return &(LS_CMD_FIELDS(LS_NAME))[1];
    case LS_K_CSTATUS:
        return &(LS_CSTATUS_FIELDS(LS_NAME))[1];
    default:
        return "";
    }
}

/*
 * The codec's physical -> raw rule (can_bus.codec.physical_to_raw), after the DBC range check: an
 * identity signal takes integers only, a scaled one rounds (v - offset) / scale half to even, as
 * Python's round().  Not cantools' *_encode: it truncates, or with use_round rounds half away from
 * zero, and divides without the offset -- other raw values on ties.  0, or -1 when refused.
 */
static int to_raw(const ls_conv_t *g, double v, int64_t *raw)
{
    if (g->identity) {
        if (v != trunc(v)) {
            return -1;
        }
        *raw = (int64_t)v;
    } else {
        *raw = (int64_t)nearbyint((v - g->offset) / g->scale);   /* round half to even, as Python */
    }
    return 0;
}

/*
 * The codec's raw -> physical rule of a float field (can_bus.codec's SignalLayout: raw / div + offset
 * for a decimal scale 1/div, correctly rounded).  Not cantools' *_decode: raw * 0.1 is not raw / 10
 * (3 * 0.1 = 0.30000000000000004), so the forces would differ in their last bit.
 */
static double from_raw(const ls_conv_t *g, int64_t raw)
{
    if (g->identity) {
        return (double)raw;
    }
    if (g->div > 0) {
        return (double)raw / (double)g->div + g->offset;
    }
    return (double)raw * g->scale + g->offset;
}

static int encode_error(ls_t *s, int kind, int i, double v)
{
    s->r.err_kind = kind;
    s->r.err_sig = i;
    s->r.err_value = v;
    return LS_ERR_ENCODE;
}

/* vals[i] -> msg->field of cantools' frame `frame`, the codec's checks in its order: the DBC range
   (*_is_in_phys_range: minimum <= v <= maximum, false for NaN and infinities), to_raw, then the raw
   range (the field's C type, *_is_in_range); a refusal returns the error naming field i */
#define LS_ENCODE(frame, i, field) \
    if (!suspension_##frame##_##field##_is_in_phys_range(vals[i]) || to_raw(&m->conv[i], vals[i], &raw) != 0 \
        || (msg->field = raw, (int64_t)msg->field != raw) || !suspension_##frame##_##field##_is_in_range(msg->field)) { \
        return encode_error(s, kind, i, vals[i]); \
    }
#define LS_ENCODE_SENSOR(i, field) LS_ENCODE(plant_sensors, i, field)
#define LS_ENCODE_PSTATUS(i, field) LS_ENCODE(plant_status, i, field)
#define LS_SET_SENSOR(i, field) case i: msg->field = raw; break;
#define LS_CMD_IN_RANGE(i, field) && suspension_actuator_cmd_##field##_is_in_range(p->field)
#define LS_CSTATUS_IN_RANGE(i, field) && suspension_ctrl_status_##field##_is_in_range(msg.field)

/* PlantSensors' physical values -> msg (Crc and Counter 0); LS_ERR_ENCODE on a value outside its range */
static int encode_sensors(ls_t *s, const double *vals, struct suspension_plant_sensors_t *msg)
{
    const ls_msg_t *m = &s->c.sensors;
    const int kind = LS_K_SENSORS;
    int64_t raw;
    (void)suspension_plant_sensors_init(msg);
    LS_SENSOR_FIELDS(LS_ENCODE_SENSOR)
    return 0;
}

static int encode_pstatus(ls_t *s, const double *vals, struct suspension_plant_status_t *msg)
{
    const ls_msg_t *m = &s->c.pstatus;
    const int kind = LS_K_PSTATUS;
    int64_t raw;
    (void)suspension_plant_status_init(msg);
    LS_PSTATUS_FIELDS(LS_ENCODE_PSTATUS)
    return 0;
}

/* PlantSensors' data field i set to a raw value (the out-of-range fault; ls_new checked i) */
static void set_sensor_raw(struct suspension_plant_sensors_t *msg, int32_t i, int64_t raw)
{
    switch (i) {
    LS_SENSOR_FIELDS(LS_SET_SENSOR)
    default:
        break;
    }
}

/* E2E-protect a packed frame with the sender's counter and advance it (the plant codec's encode) */
static void protect_next(const ls_t *s, const ls_msg_t *m, uint8_t *data, uint8_t *counter)
{
    protect(s, m, data, *counter);
    *counter = (uint8_t)((*counter + 1u) & 0x0Fu);
}

/* the raw range checks of an E2E-valid frame the plant received (the codec's decode); 1 when in range */
static int cmd_in_range(const struct suspension_actuator_cmd_t *p)
{
    return 1 LS_CMD_FIELDS(LS_CMD_IN_RANGE);
}

static int cstatus_in_range(const uint8_t *data, int len)
{
    struct suspension_ctrl_status_t msg;
    if (suspension_ctrl_status_unpack(&msg, data, (size_t)len) != 0) {
        return 0;
    }
    return 1 LS_CSTATUS_FIELDS(LS_CSTATUS_IN_RANGE);
}

/* --------------------------------------------------------------------------------------- CAN log */
static void log_frame(ls_t *s, int kind, const uint8_t *data, int len, double t)
{
    static const char hex[] = "0123456789ABCDEF";
    char *p;
    const char *q;
    int i;
    s->r.frames_logged++;
    if (s->c.log_on == LS_LOG_OFF) {
        return;
    }
    if (s->c.log_on == LS_LOG_FRAMES) {
        ls_logrec_t rec;
        memset(&rec, 0, sizeof rec);
        rec.t = t;
        rec.kind = (uint8_t)kind;
        rec.len = (uint8_t)len;
        memcpy(rec.data, data, (size_t)len);
        memcpy(s->c.log_buf + s->r.log_len, &rec, sizeof rec);
        s->r.log_len += (int64_t)sizeof rec;
        return;
    }
    if (!s->log_started) {      /* the first frame goes through python-can's ASCWriter */
        s->log_started = 1;
        s->r.first_pending = 1;
        s->r.first_kind = kind;
        s->r.first_len = len;
        s->r.first_t = t;
        s->r.started = t;
        memcpy(s->r.first_data, data, (size_t)len);
        return;
    }
    if (t != s->stamp_t) {     /* the frames of one step share their time */
        double rel = (t >= s->r.started) ? t - s->r.started : t;
        s->stamp_len = snprintf(s->stamp, sizeof s->stamp, "% 9.6f ", rel);
        s->stamp_t = t;
    }
    p = s->c.log_buf + s->r.log_len;
    memcpy(p, s->stamp, (size_t)s->stamp_len);
    p += s->stamp_len;
    for (q = s->c.lay_pre[kind]; *q; q++) {
        *p++ = *q;
    }
    for (i = 0; i < len; i++) {
        if (i) {
            *p++ = ' ';
        }
        *p++ = hex[data[i] >> 4];
        *p++ = hex[data[i] & 15];
    }
    for (q = s->c.lay_suf[kind]; *q; q++) {
        *p++ = *q;
    }
    *p++ = '\n';
    s->r.log_len = (int64_t)(p - s->c.log_buf);
}

/* ------------------------------------------------------------------------------------------- API */
#define LS_FLAG_EXTENDED 0x01u
#define LS_FLAG_REMOTE 0x02u
#define LS_FLAG_ERROR 0x04u
#define LS_FLAG_FD 0x08u
#define LS_FLAG_BRS 0x10u

/* the frame Python describes is the one cantools' code was generated for */
static int msg_is(const ls_msg_t *m, uint32_t id, uint32_t len, int extended)
{
    return m->id == id && m->len == (int32_t)len && ((m->flags & (int32_t)LS_FLAG_EXTENDED) != 0) == (extended != 0);
}

void *ls_new(const ls_config_t *cfg)
{
    ls_t *s;
    int b, i;
    if (cfg == NULL || cfg->n < 0 || !(cfg->Ts > 0) || cfg->status_period < 1 || cfg->sample == NULL
        || cfg->advance == NULL || cfg->command == NULL || cfg->io == NULL || cfg->tau == NULL || cfg->rows == NULL
        || cfg->speed_kmh == NULL
        || cfg->sensors.nsig != LS_NSENSOR || cfg->pstatus.nsig != LS_NPSTATUS || cfg->cmd.nsig != LS_NCMD
        || cfg->cstatus.nsig != LS_NCSTATUS || cfg->babble_len > LS_MAXDATA
        || !msg_is(&cfg->sensors, SUSPENSION_PLANT_SENSORS_FRAME_ID, SUSPENSION_PLANT_SENSORS_LENGTH,
                   SUSPENSION_PLANT_SENSORS_IS_EXTENDED)
        || !msg_is(&cfg->pstatus, SUSPENSION_PLANT_STATUS_FRAME_ID, SUSPENSION_PLANT_STATUS_LENGTH,
                   SUSPENSION_PLANT_STATUS_IS_EXTENDED)
        || !msg_is(&cfg->cmd, SUSPENSION_ACTUATOR_CMD_FRAME_ID, SUSPENSION_ACTUATOR_CMD_LENGTH,
                   SUSPENSION_ACTUATOR_CMD_IS_EXTENDED)
        || !msg_is(&cfg->cstatus, SUSPENSION_CTRL_STATUS_FRAME_ID, SUSPENSION_CTRL_STATUS_LENGTH,
                   SUSPENSION_CTRL_STATUS_IS_EXTENDED)) {
        return NULL;
    }
    if (cfg->controlled && (cfg->arrival == NULL
                            || (cfg->can_fd < 0 && (cfg->fw == NULL || cfg->tick == NULL || cfg->reset == NULL
                                                    || cfg->status == NULL)))) {
        return NULL;
    }
    if (cfg->faults && (cfg->sensor_fate == NULL || cfg->crc_byte == NULL || cfg->crc_mask == NULL
                        || cfg->status_sent == NULL || cfg->cmd_lost == NULL || cfg->restart == NULL
                        || cfg->babble_n == NULL || cfg->cmd_budget == NULL || cfg->cmd_fate == NULL
                        || cfg->oor_sig < 0 || cfg->oor_sig >= cfg->sensors.nsig)) {
        return NULL;
    }
    if (cfg->can_fd >= 0 && cfg->faults) {
        return NULL;
    }
    if (cfg->log_on < LS_LOG_OFF || cfg->log_on > LS_LOG_FRAMES) {
        return NULL;
    }
    if (cfg->log_on && (cfg->log_buf == NULL || cfg->log_cap < 2 * cfg->log_step_max)) {
        return NULL;
    }
    if (cfg->log_on == LS_LOG_FRAMES && cfg->log_step_max < 4 * (int64_t)sizeof(ls_logrec_t)) {
        return NULL;
    }
    for (i = 0; cfg->log_on == LS_LOG_ASC && i < LS_NLAYOUT; i++) {
        if (cfg->lay_pre[i] == NULL || cfg->lay_suf[i] == NULL) {
            return NULL;
        }
    }
    s = (ls_t *)calloc(1, sizeof *s);
    if (s == NULL) {
        return NULL;
    }
    s->c = *cfg;
    for (b = 0; b < 256; b++) {   /* CRC-8H2F, MSB first (can_bus.e2e._crc8_table) */
        unsigned c = (unsigned)b;
        int j;
        for (j = 0; j < 8; j++) {
            c = (c & 0x80u) ? (((c << 1) ^ (unsigned)cfg->crc_poly) & 0xFFu) : ((c << 1) & 0xFFu);
        }
        s->table[b] = (uint8_t)c;
    }
    s->mon_last = -1;
    s->last_mode = cfg->controlled ? 0 : -1;
    s->stamp_t = NAN;
    return s;
}

void ls_free(void *h)
{
    free(h);
}

void ls_result(const void *h, ls_result_t *out)
{
    if (h != NULL && out != NULL) {
        *out = ((const ls_t *)h)->r;
    }
}

/* the Python side wrote out the log buffer (and the first frame) */
void ls_log_taken(void *h)
{
    ls_t *s = (ls_t *)h;
    s->r.log_len = 0;
    s->r.first_pending = 0;
}

/* ------------------------------------------------------------------------------------ SocketCAN */

/* a raw CAN socket for the engine: blocking, reads time out after timeout_ms; 0 or -errno */
int ls_can_prepare(int fd, int timeout_ms)
{
    struct timeval tv;
    int fl = fcntl(fd, F_GETFL);
    if (fl < 0 || fcntl(fd, F_SETFL, fl & ~O_NONBLOCK) < 0) {
        return -errno;
    }
    tv.tv_sec = timeout_ms / 1000;
    tv.tv_usec = (timeout_ms % 1000) * 1000;
    if (setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv) < 0) {
        return -errno;
    }
    return 0;
}

/* one frame onto the bus (CAN FD when its flags say so); 0 or -errno */
static int can_write(int fd, const ls_frame_t *f)
{
    struct canfd_frame cf;
    size_t n = (f->flags & LS_FLAG_FD) ? CANFD_MTU : CAN_MTU;
    memset(&cf, 0, sizeof cf);
    cf.can_id = (f->flags & LS_FLAG_EXTENDED) ? ((f->id & CAN_EFF_MASK) | CAN_EFF_FLAG) : (f->id & CAN_SFF_MASK);
    cf.len = f->len;
    if ((f->flags & LS_FLAG_FD) && (f->flags & LS_FLAG_BRS)) {
        cf.flags = CANFD_BRS;
    }
    memcpy(cf.data, f->data, f->len);
    for (;;) {
        ssize_t w = write(fd, &cf, n);
        if (w == (ssize_t)n) {
            return 0;
        }
        if (w < 0 && errno == EINTR) {
            continue;
        }
        return w < 0 ? -errno : -EIO;
    }
}

/* the next frame from the bus; 0 or -errno (-EAGAIN / -EWOULDBLOCK: nothing within the timeout) */
static int can_read(int fd, ls_frame_t *f)
{
    struct canfd_frame cf;
    for (;;) {
        ssize_t r = read(fd, &cf, sizeof cf);
        if (r < 0 && errno == EINTR) {
            continue;
        }
        if (r < 0) {
            return -errno;
        }
        if (r != CAN_MTU && r != CANFD_MTU) {
            return -EIO;
        }
        f->id = cf.can_id & ((cf.can_id & CAN_EFF_FLAG) ? CAN_EFF_MASK : CAN_SFF_MASK);
        f->flags = (uint8_t)(((cf.can_id & CAN_EFF_FLAG) ? LS_FLAG_EXTENDED : 0u)
                             | ((cf.can_id & CAN_RTR_FLAG) ? LS_FLAG_REMOTE : 0u)
                             | ((cf.can_id & CAN_ERR_FLAG) ? LS_FLAG_ERROR : 0u)
                             | (r == CANFD_MTU ? LS_FLAG_FD : 0u)
                             | ((r == CANFD_MTU && (cf.flags & CANFD_BRS)) ? LS_FLAG_BRS : 0u));
        f->len = cf.len > LS_MAXDATA ? LS_MAXDATA : cf.len;
        memset(f->data, 0, LS_MAXDATA);
        memcpy(f->data, cf.data, f->len);
        return 0;
    }
}

/* the firmware's end of the split: serve steps until r->served == k_end (see the file comment) */
typedef struct {
    int32_t fd, pad;
    uint32_t sensors_id, sensors_flags;
    void *fw;
    ls_tick_fn tick;
} ls_serve_t;

typedef struct {
    int64_t served, frames_in, frames_out, dropped, err_rc;
} ls_serve_result_t;

int ls_serve_sizes(int64_t *out)
{
    out[0] = (int64_t)sizeof(ls_serve_t);
    out[1] = (int64_t)sizeof(ls_serve_result_t);
    return 2;
}

/* returns r->served, or LS_ERR_BUS (err_rc = -errno: -EAGAIN when no frame came within the timeout) */
int64_t ls_serve(const ls_serve_t *c, ls_serve_result_t *r, int64_t k_end)
{
    ls_frame_t rx[LS_MAXBABBLE + 2], tx[2];
    if (c == NULL || r == NULL || c->fw == NULL || c->tick == NULL) {
        return LS_ERR_ARGS;
    }
    while (r->served < k_end) {
        uint32_t nrx = 0;
        int rc, ntx, i;
        for (;;) {   /* everything up to the PlantSensors frame, which the plant sends last in a step */
            ls_frame_t *f = &rx[nrx];
            rc = can_read(c->fd, f);
            if (rc < 0) {
                r->err_rc = rc;
                return LS_ERR_BUS;
            }
            r->frames_in++;
            if (f->id == c->sensors_id && (f->flags & LS_FLAG_EXTENDED) == (c->sensors_flags & LS_FLAG_EXTENDED)) {
                nrx++;
                break;
            }
            if (nrx < LS_MAXBABBLE + 1) {   /* the last slot is the sensor frame's */
                nrx++;
            } else {
                r->dropped++;
            }
        }
        ntx = c->tick(c->fw, rx, nrx, tx);
        for (i = ntx - 1; i >= 0; i--) {   /* CtrlStatus first, ActuatorCmd last (the plant waits for it) */
            rc = can_write(c->fd, &tx[i]);
            if (rc < 0) {
                r->err_rc = rc;
                return LS_ERR_BUS;
            }
            r->frames_out++;
        }
        r->served++;
    }
    return r->served;
}

/* the plant's end: the firmware's bus gets rx[0 .. nrx); the tick's frames come back in tx */
static int split_exchange(ls_t *s, const ls_frame_t *rx, uint32_t nrx, ls_frame_t *tx)
{
    const ls_config_t *c = &s->c;
    uint32_t i;
    int rc, have_status = 0;
    for (i = 0; i < nrx; i++) {
        rc = can_write(c->can_fd, &rx[i]);
        if (rc < 0) {
            s->r.err_rc = rc;
            return LS_ERR_BUS;
        }
    }
    if (!c->controlled) {
        return 0;
    }
    for (;;) {
        ls_frame_t f;
        rc = can_read(c->can_fd, &f);
        if (rc < 0) {
            s->r.err_rc = rc;
            return LS_ERR_BUS;
        }
        if (f.id == c->cmd.id && (f.flags & LS_FLAG_EXTENDED) == ((uint32_t)c->cmd.flags & LS_FLAG_EXTENDED)) {
            tx[0] = f;
            return have_status ? 2 : 1;
        }
        if (f.id == c->cstatus.id && !have_status
            && (f.flags & LS_FLAG_EXTENDED) == ((uint32_t)c->cstatus.flags & LS_FLAG_EXTENDED)) {
            tx[1] = f;
            have_status = 1;
            continue;
        }
        s->r.foreign++;   /* anything else on the bus (another node's frames) */
    }
}

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* the plant node's handling of one ActuatorCmd that reached it (E2E monitor, decode, command) */
static int plant_command(ls_t *s, const ls_frame_t *f, int64_t k, double t)
{
    const ls_msg_t *m = &s->c.cmd;
    struct suspension_actuator_cmd_t msg;
    int counter, delta, valid = 0;
    uint8_t crc;
    s->r.mon_received++;
    if (f->len != m->len) {
        s->r.mon_crc_errors++;
    } else {
        counter = f->data[1] & 0x0F;
        crc = crc_p2(s, f->data, m->len, m->data_ids[counter]);
        if (crc != f->data[0]) {
            s->r.mon_crc_errors++;
        } else if (s->mon_last < 0) {
            valid = 1;
            s->mon_last = counter;
        } else {
            delta = (counter - s->mon_last + 16) % 16;
            if (delta == 0) {
                s->r.mon_repeated++;
            } else {
                if (delta > 1) {
                    s->r.mon_counter_jumps++;
                    s->r.mon_lost_frames += delta - 1;
                }
                s->mon_last = counter;
                valid = delta <= s->c.max_delta_counter;
            }
        }
    }
    if (!valid) {
        s->r.bad_cmd++;          /* the actuator keeps its last setpoint */
        return 0;
    }
    s->r.mon_valid++;
    (void)suspension_actuator_cmd_unpack(&msg, f->data, (size_t)f->len);   /* f->len == m->len: checked above */
    if (!cmd_in_range(&msg)) {
        memcpy(s->r.err_data, f->data, (size_t)f->len);
        s->r.err_len = f->len;
        s->r.err_kind = LS_K_CMD;
        return LS_ERR_DECODE;
    }
    {
        double u0 = from_raw(&m->conv[0], msg.force_f);
        double u1 = from_raw(&m->conv[1], msg.force_r);
        int64_t mode = msg.mode;
        double jd = nearbyint(t / s->c.Ts);    /* round(t / Ts) */
        int64_t j = (int64_t)jd;
        double a;
        int rc;
        (void)k;
        if (s->c.delay_random) {
            if (s->n_cmd >= s->c.n) {
                s->r.err_rc = -100;
                return LS_ERR_PLANT;
            }
            a = jd * s->c.Ts + s->c.arrival[s->n_cmd];
        } else {
            if (j < 0 || j >= s->c.n) {
                s->r.err_rc = -101;
                return LS_ERR_PLANT;
            }
            a = s->c.arrival[j];
        }
        s->n_cmd++;
        s->last_u0 = u0;
        s->last_u1 = u1;
        s->last_mode = (int32_t)mode;
        rc = s->c.command(s->c.plant, a, jd, u0, u1);
        if (rc < 0) {
            s->r.err_rc = rc;
            return LS_ERR_PLANT;
        }
    }
    return 0;
}

static int frame_ok(const ls_frame_t *f, const ls_msg_t *m)
{
    return f->id == m->id && f->len == (uint8_t)m->len && f->flags == (uint8_t)m->flags;
}

/*
 * Run steps until step k_end (exclusive) or the end of the run; returns the next step to run
 * (k_end when done), or a negative LS_ERR_* (the step in err_step).  With the CAN log on, returns
 * early when the buffer could not take another step: write it out, ls_log_taken(), call again.
 */
int64_t ls_run(void *h, int64_t k_end)
{
    ls_t *s = (ls_t *)h;
    const ls_config_t *c;
    int64_t k;
    double t_start;
    if (s == NULL) {
        return LS_ERR_ARGS;
    }
    c = &s->c;
    if (k_end > c->n) {
        k_end = c->n;
    }
    t_start = now_s();
    for (k = s->r.k; k < k_end; k++) {
        const double t = (double)k * c->Ts;
        const double *io = c->io;
        double vals[LS_MAXSIG];
        double *row;
        ls_frame_t rx[LS_MAXBABBLE + 2];
        ls_frame_t tx[2];
        uint8_t st[LS_MAXDATA], se[LS_MAXDATA];
        struct suspension_plant_status_t pstatus;
        struct suspension_plant_sensors_t sensors;
        uint32_t nrx = 0;
        int rc, i, has_status, status_ok, sensor_ok = 1, fate = FATE_OK, nb = 0, sat0, sat1;
        double tau;
        if (c->log_on && c->log_cap - s->r.log_len < c->log_step_max) {
            break;
        }
        /* 1. sample */
        rc = c->sample(c->plant);
        if (rc < 0) {
            s->r.err_rc = rc;
            s->r.err_step = k;
            s->r.k = k;
            return LS_ERR_PLANT;
        }
        sat0 = rc & 1;
        sat1 = (rc >> 1) & 1;
        tau = c->tau[k];
        /* 2. encode (the codec's E2E senders count every frame encoded) */
        has_status = (k % c->status_period) == 0;
        if (has_status) {
            double d = nearbyint(tau * 1e6);
            vals[0] = (double)k;
            vals[1] = d < 65535.0 ? d : 65535.0;
            vals[2] = (double)sat0;
            vals[3] = (double)sat1;
            rc = encode_pstatus(s, vals, &pstatus);
            if (rc < 0) {
                s->r.err_step = k;
                s->r.k = k;
                return rc;
            }
            (void)suspension_plant_status_pack(st, &pstatus, (size_t)c->pstatus.len);
            protect_next(s, &c->pstatus, st, &s->tx_pstatus);
        }
        for (i = 0; i < 8; i++) {
            vals[i] = io[i];
        }
        vals[8] = io[8];
        vals[9] = (double)k;
        vals[10] = c->speed_kmh[k];
        rc = encode_sensors(s, vals, &sensors);
        if (rc < 0) {
            s->r.err_step = k;
            s->r.k = k;
            return rc;
        }
        (void)suspension_plant_sensors_pack(se, &sensors, (size_t)c->sensors.len);
        protect_next(s, &c->sensors, se, &s->tx_sensors);
        /* 3. faults */
        status_ok = has_status;
        if (c->faults) {
            nb = c->babble_n[k];
            if (has_status) {
                status_ok = c->status_sent[k];
            }
            fate = c->sensor_fate[k];
            switch (fate) {
            case FATE_MISSING:
                sensor_ok = 0;
                break;
            case FATE_CRC:
                se[c->crc_byte[k]] ^= c->crc_mask[k];
                break;
            case FATE_REPEATED:
                memcpy(se, s->prev, (size_t)c->sensors.len);
                break;
            case FATE_OUT_OF_RANGE: {   /* the frame packed again with one raw value replaced */
                uint8_t counter = (uint8_t)(se[1] & 0x0Fu);
                set_sensor_raw(&sensors, c->oor_sig, c->oor_raw);
                (void)suspension_plant_sensors_pack(se, &sensors, (size_t)c->sensors.len);
                protect(s, &c->sensors, se, counter);   /* same counter, valid CRC */
                break;
            }
            default:
                break;
            }
            if (sensor_ok && fate != FATE_CRC) {
                memcpy(s->prev, se, (size_t)c->sensors.len);
            }
        }
        /* what the plant logs as sent, then what the firmware's bus holds: babble, status, sensors */
        if (status_ok) {
            log_frame(s, LS_K_PSTATUS, st, c->pstatus.len, t);
        }
        if (sensor_ok) {
            log_frame(s, LS_K_SENSORS, se, c->sensors.len, t);
        }
        if (!c->controlled && c->can_fd >= 0) {   /* an uncontrolled run still puts its frames on the bus */
            ls_frame_t f[2];
            uint32_t m = 0;
            if (status_ok) {
                f[m].id = c->pstatus.id;
                f[m].flags = (uint8_t)c->pstatus.flags;
                f[m].len = (uint8_t)c->pstatus.len;
                memcpy(f[m++].data, st, (size_t)c->pstatus.len);
            }
            f[m].id = c->sensors.id;
            f[m].flags = (uint8_t)c->sensors.flags;
            f[m].len = (uint8_t)c->sensors.len;
            memcpy(f[m++].data, se, (size_t)c->sensors.len);
            rc = split_exchange(s, f, m, NULL);
            if (rc < 0) {
                s->r.err_step = k;
                s->r.k = k;
                return rc;
            }
        }
        if (c->controlled) {
            int ntx, j, kept_cmd = 0, kept_status = 0;
            double budget = c->faults ? c->cmd_budget[k] : NAN;
            int has_budget = !isnan(budget);
            double a0;
            for (i = 0; i < nb; i++) {
                ls_frame_t *f = &rx[nrx++];
                f->id = c->babble_id;
                f->flags = (uint8_t)c->babble_flags;
                f->len = (uint8_t)c->babble_len;
                memset(f->data, 0, (size_t)c->babble_len);
                f->data[0] = 0xBA;
                f->data[1] = (uint8_t)(k & 0xFF);
                f->data[2] = (uint8_t)(i & 0xFF);
            }
            if (status_ok) {
                ls_frame_t *f = &rx[nrx++];
                f->id = c->pstatus.id;
                f->flags = (uint8_t)c->pstatus.flags;
                f->len = (uint8_t)c->pstatus.len;
                memcpy(f->data, st, (size_t)c->pstatus.len);
            }
            if (sensor_ok) {
                ls_frame_t *f = &rx[nrx++];
                f->id = c->sensors.id;
                f->flags = (uint8_t)c->sensors.flags;
                f->len = (uint8_t)c->sensors.len;
                memcpy(f->data, se, (size_t)c->sensors.len);
            }
            /* 4. restart, tick (or, split, the firmware's process over the bus) */
            if (c->can_fd >= 0) {
                ntx = split_exchange(s, rx, nrx, tx);
                if (ntx < 0) {
                    s->r.err_step = k;
                    s->r.k = k;
                    return ntx;
                }
            } else {
                a0 = now_s();
                if (c->faults && c->restart[k]) {
                    if (s->r.restarts < c->restart_cap) {
                        c->status(c->fw, c->restart_status + s->r.restarts * c->status_words);
                    }
                    c->reset(c->fw);
                    s->r.restarts++;
                }
                ntx = c->tick(c->fw, rx, nrx, tx);
                s->r.fw_s += now_s() - a0;
            }
            if (ntx < 1 || ntx > 2 || !frame_ok(&tx[0], &c->cmd) || (ntx == 2 && !frame_ok(&tx[1], &c->cstatus))) {
                const ls_frame_t *bad = (ntx >= 1 && !frame_ok(&tx[0], &c->cmd)) ? &tx[0] : &tx[ntx > 1 ? 1 : 0];
                memcpy(s->r.err_data, bad->data, LS_MAXDATA);
                s->r.err_len = bad->len;
                s->r.err_kind = (int64_t)bad->id;
                s->r.err_step = k;
                s->r.k = k;
                return LS_ERR_FRAME;
            }
            /* 5. FaultInjector.filter_commands */
            for (j = 0; j < ntx; j++) {
                int is_cmd = j == 0;
                if (c->faults && is_cmd && c->cmd_lost[k]) {
                    s->r.cmd_lost++;
                    continue;
                }
                if (has_budget) {
                    double need = is_cmd ? c->ft_cmd : c->ft_cstatus;
                    if (need > budget) {
                        if (is_cmd) {
                            s->r.starved_cmd++;
                        } else {
                            s->r.starved_ctrl_status++;
                        }
                        continue;
                    }
                    budget -= need;
                }
                if (is_cmd) {
                    kept_cmd = 1;
                } else {
                    kept_status = 1;
                }
            }
            if (c->faults) {
                c->cmd_fate[k] = kept_cmd ? FATE_OK : FATE_MISSING;
            }
            /* 6. the plant receives: babble frames, CtrlStatus, ActuatorCmd (the order they were sent) */
            for (i = 0; i < nb; i++) {
                s->r.foreign++;
                log_frame(s, LS_K_BABBLE, rx[i].data, c->babble_len, t);
            }
            if (kept_status) {
                const ls_frame_t *f = &tx[1];
                log_frame(s, LS_K_CSTATUS, f->data, f->len, t);
                if (crc_p2(s, f->data, f->len, c->cstatus.data_ids[f->data[1] & 0x0F]) == f->data[0]) {
                    if (!cstatus_in_range(f->data, f->len)) {
                        memcpy(s->r.err_data, f->data, (size_t)f->len);
                        s->r.err_len = f->len;
                        s->r.err_kind = LS_K_CSTATUS;
                        s->r.err_step = k;
                        s->r.k = k;
                        return LS_ERR_DECODE;
                    }
                    memcpy(s->r.ctrl_status, f->data, (size_t)f->len);
                    s->r.have_ctrl_status = 1;
                }
            }
            if (kept_cmd) {
                log_frame(s, LS_K_CMD, tx[0].data, tx[0].len, t);
                rc = plant_command(s, &tx[0], k, t);
                if (rc < 0) {
                    s->r.err_step = k;
                    s->r.k = k;
                    return rc;
                }
            }
        }
        /* 7. the row (before advancing: the sample of step k), then integrate */
        row = c->rows + k * LS_NCOL;
        row[0] = t;
        for (i = 0; i < 8; i++) {
            row[1 + i] = io[i];
        }
        row[9] = io[8];
        row[10] = c->controlled ? s->last_u0 : 0.0;
        row[11] = c->controlled ? s->last_u1 : 0.0;
        row[12] = io[9];
        row[13] = io[10];
        row[14] = tau;
        row[15] = (double)sat0;
        row[16] = (double)sat1;
        row[17] = (double)s->last_mode;
        rc = c->advance(c->plant);
        if (rc < 0) {
            s->r.err_rc = rc;
            s->r.err_step = k;
            s->r.k = k;
            return LS_ERR_PLANT;
        }
    }
    s->r.k = k;
    s->r.total_s += now_s() - t_start;
    return k;
}

/* ---------------------------------------------------------------------------------- signals.csv */
/*
 * "%.17g" (Python's "%.17g" % v, glibc's printf: the correctly rounded 17 significant digits).
 * Fast path, exact: |v| = m 2^e (m < 2^53), and for k = 16 - E in [0, 27] (1e-11 <= |v| < 1e17),
 * |v| 10^k = m 5^k 2^(e + k) with m 5^k < 2^117 held in an unsigned 128-bit integer; D is its
 * integer part rounded half to even on the remainder.  Elsewhere snprintf formats.
 */
static char *g17_slow(char *p, double v)
{
    return p + sprintf(p, "%.17g", v);
}

#if defined(__SIZEOF_INT128__)
#define LS_FAST_G17 1
__extension__ typedef unsigned __int128 ls_u128;
static uint64_t p5[28];

static void init_p5(void)
{
    int i;
    p5[0] = 1u;
    for (i = 1; i < 28; i++) {
        p5[i] = p5[i - 1] * 5u;   /* 5^27 < 2^63 */
    }
}

static char *g17_fast(char *p, double v)
{
    uint64_t bits, m, D = 0;
    int be, e, E, tries, k, sh, i, last, n = 0;
    char d[17];
    memcpy(&bits, &v, sizeof bits);
    be = (int)((bits >> 52) & 0x7FFu);
    m = bits & 0xFFFFFFFFFFFFFULL;
    if (be == 0) {
        return g17_slow(p, v);        /* subnormal: far outside the fast range */
    }
    m |= (uint64_t)1 << 52;
    e = be - 1075;                    /* |v| = m 2^e */
    E = (int)floor((double)(e + 52) * 0.30102999566398119521);   /* E or E - 1: corrected below */
    for (tries = 0; tries < 4; tries++) {
        ls_u128 P, q, rem, half;
        k = 16 - E;
        if (k < 0 || k > 27) {
            return g17_slow(p, v);
        }
        P = (ls_u128)m * p5[k];
        sh = -(e + k);                /* |v| 10^k = P / 2^sh */
        if (sh <= 0 || sh >= 127) {
            return g17_slow(p, v);
        }
        q = P >> sh;
        if (q < (ls_u128)10000000000000000ULL) {
            E--;
            continue;
        }
        if (q >= (ls_u128)100000000000000000ULL) {
            E++;
            continue;
        }
        rem = P & ((((ls_u128)1) << sh) - 1u);
        half = ((ls_u128)1) << (sh - 1);
        D = (uint64_t)q;
        if (rem > half || (rem == half && (D & 1u))) {
            D++;
        }
        break;
    }
    if (tries == 4) {
        return g17_slow(p, v);
    }
    if (D >= 100000000000000000ULL) {
        D = 10000000000000000ULL;
        E++;
    }
    for (i = 16; i >= 0; i--) {
        d[i] = (char)('0' + (int)(D % 10u));
        D /= 10u;
    }
    for (last = 16; last > 0 && d[last] == '0'; last--) {
    }
    if (signbit(v)) {
        p[n++] = '-';
    }
    if (E < -4 || E >= 17) {
        int x = E < 0 ? -E : E;
        p[n++] = d[0];
        if (last > 0) {
            p[n++] = '.';
            for (i = 1; i <= last; i++) {
                p[n++] = d[i];
            }
        }
        p[n++] = 'e';
        p[n++] = E < 0 ? '-' : '+';
        if (x >= 100) {
            p[n++] = (char)('0' + x / 100);
        }
        p[n++] = (char)('0' + (x / 10) % 10);
        p[n++] = (char)('0' + x % 10);
    } else if (E >= 0) {
        for (i = 0; i <= E; i++) {
            p[n++] = d[i];
        }
        if (last > E) {
            p[n++] = '.';
            for (i = E + 1; i <= last; i++) {
                p[n++] = d[i];
            }
        }
    } else {
        p[n++] = '0';
        p[n++] = '.';
        for (i = 0; i < -E - 1; i++) {
            p[n++] = '0';
        }
        for (i = 0; i <= last; i++) {
            p[n++] = d[i];
        }
    }
    return p + n;
}
#endif

static char *put_g17(char *p, double v)
{
    if (isnan(v)) {
        memcpy(p, "nan", 3);
        return p + 3;
    }
    if (isinf(v)) {
        if (v < 0) {
            memcpy(p, "-inf", 4);
            return p + 4;
        }
        memcpy(p, "inf", 3);
        return p + 3;
    }
    if (v == 0.0) {
        if (signbit(v)) {
            memcpy(p, "-0", 2);
            return p + 2;
        }
        *p = '0';
        return p + 1;
    }
#ifdef LS_FAST_G17
    return g17_fast(p, v);
#else
    return g17_slow(p, v);
#endif
}

/* "%.17g" of each value (tests): out holds n strings of 32 bytes */
void ls_format_g17(const double *v, int64_t n, char *out)
{
    int64_t i;
#ifdef LS_FAST_G17
    init_p5();
#endif
    for (i = 0; i < n; i++) {
        char *e = put_g17(out + 32 * i, v[i]);
        *e = '\0';
    }
}

/*
 * Append rows of data (nrows x ncols, row-major) to path as hil.outputs.write_signals_csv formats
 * them: "%.17g" floats, "%d" (truncated) for the columns with is_int[j]; lines joined by "\n".
 * Returns 0, or -1 when the file could not be written.
 */
int ls_write_csv(const char *path, const double *data, int64_t nrows, int32_t ncols, const uint8_t *is_int)
{
    FILE *f = fopen(path, "ab");
    char *buf;
    int64_t r;
    size_t cap = (size_t)ncols * 32u + 16u, fill = 0, block = (size_t)1 << 20;
    int err = 0;
    if (f == NULL) {
        return -1;
    }
#ifdef LS_FAST_G17
    init_p5();
#endif
    buf = (char *)malloc(block + cap);
    if (buf == NULL) {
        fclose(f);
        return -1;
    }
    for (r = 0; r < nrows; r++) {
        const double *row = data + r * ncols;
        char *p = buf + fill;
        int32_t j;
        for (j = 0; j < ncols; j++) {
            if (j) {
                *p++ = ',';
            }
            if (is_int[j] && isfinite(row[j])) {
                p += sprintf(p, "%lld", (long long)row[j]);
            } else {
                p = put_g17(p, row[j]);
            }
        }
        *p++ = '\n';
        fill = (size_t)(p - buf);
        if (fill >= block) {
            if (fwrite(buf, 1, fill, f) != fill) {
                err = 1;
                break;
            }
            fill = 0;
        }
    }
    if (!err && fill && fwrite(buf, 1, fill, f) != fill) {
        err = 1;
    }
    free(buf);
    if (fclose(f) != 0) {
        err = 1;
    }
    return err ? -1 : 0;
}
