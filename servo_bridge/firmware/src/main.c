/*
 * Servo-bridge firmware: receives FRAME/CONFIG/PING packets (docs/serial_protocol.md) on the UART,
 * drives the CD4017 clock/reset lines from Timer1 (output.c) and answers with STATUS packets.
 *
 * Main loop: bytes from the RX ring -> COBS framer (0x00 delimited, 248-byte limit) -> decode ->
 * CRC-16/CCITT-FALSE -> version/length -> message checks -> state change -> STATUS reply. It
 * sleeps (idle mode) whenever there is nothing to do; every interrupt wakes it.
 */
#include <avr/io.h>
#include <avr/interrupt.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <util/atomic.h>
#include <util/crc16.h>
#include <string.h>
#include "board.h"
#include "output.h"
#include "uart.h"

#define PROTOCOL_VERSION 1u
#define T_FRAME  0x01u
#define T_CONFIG 0x02u
#define T_PING   0x03u
#define T_STATUS 0x81u
#define MAX_ENCODED 248u              /* longest valid COBS-encoded packet, without delimiters */
#define STATUS_LEN 33u
#define FRAME_FLAG_LIMP 0x01u
#define ST_CONFIGURED 0x01u
#define ST_OUTPUT     0x02u
#define ST_LAST_LIMP  0x04u

/* Hardware watchdog: reboots the MCU if the main loop stops (it runs at least once per period). */
void wdt_init_early(void) __attribute__((naked, used, section(".init3")));
void wdt_init_early(void)
{
    MCUSR = 0;
    wdt_disable();
    /* RESET lines high and clocks low before the C runtime clears RAM (a few hundred us) */
    PORTB = IDLE_PINS & PORTB_PINS;
    PORTD = (IDLE_PINS & PORTD_PINS) | PORTD_KEEP;
    DDRB = PORTB_PINS;
    DDRD = PORTD_PINS;
}

typedef struct {
    uint8_t configured;
    uint8_t n_channels;
    uint16_t frame_us, gap_us, min_us, max_us;
    out_layout_t layout;
} config_t;

static config_t cfg;
static uint8_t acc[MAX_ENCODED];     /* COBS bytes since the last 0x00; decoded in place */
static uint8_t acc_len, acc_overflow;

static uint16_t ack_seq, last_seq, my_seq;
static uint8_t have_last_seq;
static uint32_t frames_ok, crc_errors, framing_errors, rejected, seq_gaps;

static inline uint16_t get16(const uint8_t *p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }
static inline void put16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static inline void put32(uint8_t *p, uint32_t v)
{
    put16(p, (uint16_t)v);
    put16(p + 2, (uint16_t)(v >> 16));
}

/* COBS decode (in place is safe: the output never overtakes the input). -1: malformed. */
static int16_t cobs_decode(const uint8_t *in, uint8_t len, uint8_t *out)
{
    uint8_t i = 0, o = 0;
    while (i < len) {
        uint8_t code = in[i++];
        if ((uint16_t)i + code - 1u > len)
            return -1;
        for (uint8_t k = 1; k < code; k++)
            out[o++] = in[i++];
        if (code != 0xFF && i < len)
            out[o++] = 0x00;
    }
    return o;
}

/* COBS encode; `out` needs len + len / 254 + 1 bytes. Returns the encoded length. */
static uint8_t cobs_encode(const uint8_t *in, uint8_t len, uint8_t *out)
{
    uint8_t o = 1, code_at = 0, code = 1;
    for (uint8_t i = 0; i < len; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = in[i];
            if (++code == 0xFF) {
                out[code_at] = code;
                code_at = o++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    return o;
}

static uint16_t crc16(const uint8_t *p, uint8_t len)
{
    uint16_t crc = 0xFFFF;                 /* CRC-16/CCITT-FALSE = xmodem update from 0xFFFF */
    for (uint8_t i = 0; i < len; i++)
        crc = _crc_xmodem_update(crc, p[i]);
    return crc;
}

static void send_status(void)
{
    uint8_t raw[5 + STATUS_LEN + 2];
    uint8_t wire[1 + sizeof raw + 1 + 1];
    uint8_t wd, fs, flags, pulsing, limp;
    uint32_t out_frames, up;

    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        wd = out_watchdog;
        fs = out_failsafe;
        pulsing = out_pulsing;
        limp = out_last_limp;
        out_frames = out_output_frames;
    }
    up = out_uptime_ms();
    flags = (cfg.configured ? ST_CONFIGURED : 0) | (pulsing ? ST_OUTPUT : 0) | (limp ? ST_LAST_LIMP : 0);

    raw[0] = PROTOCOL_VERSION;
    raw[1] = T_STATUS;
    put16(raw + 2, my_seq++);
    raw[4] = STATUS_LEN;
    uint8_t *s = raw + 5;
    put16(s + 0, ack_seq);
    put32(s + 2, frames_ok);
    put32(s + 6, crc_errors);
    put32(s + 10, framing_errors);
    put32(s + 14, rejected);
    put32(s + 18, seq_gaps);
    put32(s + 22, out_frames);
    put32(s + 26, up);
    s[30] = wd;
    s[31] = fs;
    s[32] = flags;
    uint16_t crc = crc16(raw, 5 + STATUS_LEN);
    raw[5 + STATUS_LEN] = (uint8_t)(crc >> 8);       /* CRC big-endian */
    raw[6 + STATUS_LEN] = (uint8_t)crc;

    wire[0] = 0x00;
    uint8_t n = cobs_encode(raw, sizeof raw, wire + 1);
    wire[1 + n] = 0x00;
    uart_write(wire, (uint8_t)(n + 2u));           /* ring full: this STATUS is dropped */
}

/* Section 4.1 checks of one set of pulses against the configuration (plus MIN_PULSE_US and
 * MIN_TAIL_US, this firmware's timing limits). */
static uint8_t pulses_ok(const uint16_t *p, const config_t *c)
{
    for (uint8_t k = 0; k < c->layout.n_counters; k++) {
        uint32_t sum = 0;
        uint16_t mx = 0;
        for (uint8_t j = 0; j < c->layout.counter_channels[k]; j++, p++) {
            if (*p < c->min_us || *p > c->max_us || *p < MIN_PULSE_US)
                return 0;
            sum += *p;
            if (*p > mx)
                mx = *p;
        }
        if (sum + c->gap_us > c->frame_us)
            return 0;
        uint16_t quiet = (uint16_t)(c->frame_us - sum);
        if (quiet <= mx || quiet < MIN_TAIL_US)
            return 0;
    }
    return 1;
}

static uint8_t handle_config(const uint8_t *pl, uint8_t len)
{
    if (len < 13)
        return 0;
    config_t c;
    uint16_t watchdog_ms = get16(pl);
    uint8_t failsafe = pl[2];
    c.frame_us = get16(pl + 3);
    c.gap_us = get16(pl + 5);
    c.min_us = get16(pl + 7);
    c.max_us = get16(pl + 9);
    c.n_channels = pl[11];
    c.layout.n_counters = pl[12];
    c.configured = 1;
    uint8_t nc = c.layout.n_counters, n = c.n_channels;
    if (nc < 1 || nc > MAX_COUNTERS || n < 1 || n > MAX_CHANNELS || len != 13u + nc + 2u * n)
        return 0;
    uint8_t sum = 0;
    for (uint8_t k = 0; k < nc; k++) {
        uint8_t ch = pl[13 + k];
        if (ch < 1 || ch > MAX_PER_COUNTER)
            return 0;
        c.layout.counter_channels[k] = ch;
        sum += ch;
    }
    if (sum != n || failsafe > FS_LIMP || c.min_us >= c.max_us || watchdog_ms == 0)
        return 0;
    if (c.gap_us == 0 || c.gap_us >= c.frame_us || c.max_us >= c.frame_us)
        return 0;
    if (c.frame_us < FRAME_US_MIN || c.frame_us > FRAME_US_MAX)
        return 0;
#ifdef DIRECT_MODE
    if (n > DIRECT_MAX_CHANNELS)           /* one pin per servo: D4..D11 */
        return 0;
#endif
    uint16_t neutral[MAX_CHANNELS];
    for (uint8_t i = 0; i < n; i++)
        neutral[i] = get16(pl + 13 + nc + 2 * i);
    if (!pulses_ok(neutral, &c))      /* the NEUTRAL fail-safe must be producible */
        return 0;

    int8_t t = out_free_table();
    out_build(t, neutral, &c.layout);
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        out_neutral = t;
        out_latest = NO_TABLE;            /* HOLD forgets pulses of the old configuration */
        out_last_limp = 0;
        out_watchdog = WD_WAITING;
        out_failsafe = failsafe;
        out_watchdog_us = (uint32_t)watchdog_ms * 1000u;
    }
    out_set_frame_us(c.frame_us);
    cfg = c;
    return 1;
}

static uint8_t handle_frame(const uint8_t *pl, uint8_t len)
{
    if (!cfg.configured || len < 2)
        return 0;
    uint8_t flags = pl[0], n = pl[1];
    if (n != cfg.n_channels || len != 2u + 2u * n || (flags & (uint8_t)~FRAME_FLAG_LIMP))
        return 0;
    if (flags & FRAME_FLAG_LIMP) {
        uint32_t now = out_now_us();
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
            out_last_limp = 1;
            out_last_frame_us = now;
            out_watchdog = WD_OK;
        }
        return 1;
    }
    uint16_t pulses[MAX_CHANNELS];
    for (uint8_t i = 0; i < n; i++)
        pulses[i] = get16(pl + 2 + 2 * i);
    if (!pulses_ok(pulses, &cfg))
        return 0;
    int8_t t = out_free_table();
    out_build(t, pulses, &cfg.layout);
    uint32_t now = out_now_us();
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        out_latest = t;                   /* used from the next period start */
        out_last_limp = 0;
        out_last_frame_us = now;
        out_watchdog = WD_OK;
    }
    return 1;
}

/* One decoded packet (section 2 rule 3, then section 4). */
static void handle_packet(const uint8_t *p, uint8_t len)
{
    if (len < 7) {
        framing_errors++;
        return;
    }
    if (crc16(p, len) != 0) {             /* CRC over data + big-endian CRC is 0 when intact */
        crc_errors++;
        return;
    }
    if (p[0] != PROTOCOL_VERSION || p[4] != (uint8_t)(len - 7u)) {
        framing_errors++;
        return;
    }
    uint16_t seq = get16(p + 2);
    uint16_t gap = have_last_seq ? (uint16_t)(seq - last_seq - 1u) : 0;
    uint8_t ok;
    ack_seq = seq;
    switch (p[1]) {
    case T_FRAME:  ok = handle_frame(p + 5, p[4]); if (ok) frames_ok++; break;
    case T_CONFIG: ok = handle_config(p + 5, p[4]); break;
    case T_PING:   ok = (p[4] == 0); break;
    default:       ok = 0; break;
    }
    if (!ok)
        rejected++;
    if (p[1] == T_CONFIG && ok) {
        have_last_seq = 0;                /* a new session: the next packet is not a gap */
    } else {
        seq_gaps += gap;
        last_seq = seq;
        have_last_seq = 1;
    }
    send_status();
}

/* Section 2 receiver rules 1 and 2. */
static void rx_byte(uint8_t b)
{
    if (b != 0) {
        if (acc_overflow)
            return;
        if (acc_len >= MAX_ENCODED) {
            acc_overflow = 1;
            acc_len = 0;
            framing_errors++;
            return;
        }
        acc[acc_len++] = b;
        return;
    }
    if (acc_overflow) {
        acc_overflow = 0;
        return;
    }
    if (acc_len == 0)
        return;
    int16_t n = cobs_decode(acc, acc_len, acc);
    acc_len = 0;
    if (n < 0) {
        framing_errors++;
        return;
    }
    handle_packet(acc, (uint8_t)n);
}

int main(void)
{
    out_init(20000u);                 /* first: RESET lines high, clocks low */
    uart_init();
    wdt_enable(WDTO_250MS);
    set_sleep_mode(SLEEP_MODE_IDLE);
    sei();
    for (;;) {
        int16_t c;
        wdt_reset();
        while ((c = uart_getc()) >= 0)
            rx_byte((uint8_t)c);
        if (out_tripped_event) {
            out_tripped_event = 0;
            send_status();            /* once, unsolicited, when the watchdog trips */
        }
        cli();
        if (!uart_rx_pending() && !out_tripped_event) {
            sleep_enable();
            sei();                    /* the instruction after SEI runs before any interrupt */
            sleep_cpu();
            sleep_disable();
        }
        sei();
    }
}
