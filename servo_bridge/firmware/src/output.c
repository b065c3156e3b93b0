/*
 * Output timing. Timer1 runs free in CTC mode with a period of exactly frame_us (0.5 us ticks), so
 * clock edge 0 of every period comes exactly frame_us after the previous one whatever the host
 * does. At each wrap (COMPA) the ISR decides what the new period carries (watchdog, fail-safe,
 * newest FRAME: one pointer switch, the tables are prebuilt by the main loop) and arms COMPB.
 * COMPB wakes WAKE_TICKS before each event and spins on TCNT1 to the exact tick, then writes the
 * pins; events closer together than the wake-up time are issued in the same run.
 */
#include <avr/io.h>
#include <avr/interrupt.h>
#include <util/atomic.h>
#include "output.h"

volatile uint8_t out_watchdog = WD_WAITING;
volatile uint8_t out_failsafe = FS_LIMP;
volatile uint32_t out_watchdog_us = 100000u;
volatile uint32_t out_last_frame_us;
volatile int8_t out_latest = NO_TABLE;
volatile int8_t out_neutral = NO_TABLE;
volatile uint8_t out_last_limp;
volatile uint8_t out_pulsing;
volatile uint32_t out_output_frames;
volatile uint8_t out_tripped_event;

static out_table_t tables[N_TABLES];
static volatile int8_t active = NO_TABLE;     /* table played in the current period */
static const out_event_t *volatile ev_next;   /* next event of the current period */
static volatile uint8_t ev_left;
static volatile uint8_t led;

static volatile uint16_t frame_us_cur = 20000u;   /* length of the running timer cycle */
static volatile uint16_t frame_us_next = 20000u;
static volatile uint8_t top_pending;
static volatile uint32_t base_us;                 /* time of the running cycle's tick 0 */
static volatile uint32_t up_ms;
static volatile uint16_t up_rem_us;

static void pins_idle(void)
{
    /* no pulses: all clocks low, every counter held in reset (every servo output low) */
    PORTD = (PORTD & (uint8_t)~CLOCK_MASK_D);
    PORTB = (PORTB & (uint8_t)~LED_BIT_B) | RESET_MASK_B;
}

void out_init(uint16_t frame_us)
{
    DDRB |= RESET_MASK_B | LED_BIT_B;
    DDRD |= CLOCK_MASK_D;
    pins_idle();
    frame_us_cur = frame_us_next = frame_us;
    TCCR1A = 0;
    TCCR1B = 0;
    TCNT1 = 0;
    OCR1A = (uint16_t)(2u * frame_us - 1u);
    OCR1B = 0xFFFF;                      /* beyond TOP: never matches until armed */
    TIFR1 = _BV(OCF1A) | _BV(OCF1B);
    TIMSK1 = _BV(OCIE1A) | _BV(OCIE1B);
    TCCR1B = _BV(WGM12) | _BV(CS11);     /* CTC, TOP = OCR1A, clk/8 */
}

void out_set_frame_us(uint16_t frame_us)
{
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        frame_us_next = frame_us;
        top_pending = (frame_us != frame_us_cur);
    }
}

uint32_t out_now_us(void)
{
    uint32_t b;
    uint16_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        t = TCNT1;
        b = base_us;
        /* wrapped but the COMPA ISR has not run yet */
        if ((TIFR1 & _BV(OCF1A)) && t < 1000u)
            b += frame_us_cur;
    }
    return b + (t >> 1);
}

uint32_t out_uptime_ms(void)
{
    uint32_t ms;
    uint16_t rem, t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        ms = up_ms;
        rem = up_rem_us;
        t = TCNT1;
    }
    return ms + (rem + (t >> 1)) / 1000u;
}

int8_t out_free_table(void)
{
    for (int8_t i = 0; i < (int8_t)N_TABLES; i++)
        if (i != active && i != out_latest && i != out_neutral)
            return i;
    return NO_TABLE;   /* unreachable: at most three tables are in use */
}

void out_build(int8_t idx, const uint16_t *pulses_us, const out_layout_t *layout)
{
    out_table_t *tb = &tables[(uint8_t)idx];
    uint16_t start[MAX_COUNTERS][MAX_PER_COUNTER + 1];   /* clock edge times, then the reset */
    uint8_t k[MAX_COUNTERS], pos[MAX_COUNTERS];
    uint8_t nc = layout->n_counters, pins = RESET_MASK_B, n = 0;

    for (uint8_t c = 0; c < nc; c++) {
        uint16_t t = 0;
        k[c] = layout->counter_channels[c];
        for (uint8_t j = 0; j < k[c]; j++) {
            start[c][j] = t;
            t += *pulses_us++;
        }
        start[c][k[c]] = t;
        pos[c] = 0;
        pins &= (uint8_t)~PIN_RESET(c);   /* counters in use leave reset before edge 0 */
    }
    tb->ev[n].tick = START_TICKS - PRE_US * TICKS_PER_US;
    tb->ev[n++].pins = pins;

    /* Each counter's changes, in order: clock high/low per channel, then reset high/low.
     * Merge them by time; changes at the same time become one event. */
    for (;;) {
        uint16_t tmin = 0xFFFF;
        for (uint8_t c = 0; c < nc; c++) {
            uint8_t i = pos[c];
            if (i >= 2u * k[c] + 2u)
                continue;
            uint16_t t = (i < 2u * k[c]) ? start[c][i >> 1] + ((i & 1u) ? CLOCK_HIGH_US : 0u)
                       : start[c][k[c]] + ((i & 1u) ? RESET_WIDTH_US : 0u);
            if (t < tmin)
                tmin = t;
        }
        if (tmin == 0xFFFF)
            break;
        for (uint8_t c = 0; c < nc; c++) {
            uint8_t i = pos[c];
            if (i >= 2u * k[c] + 2u)
                continue;
            uint16_t t = (i < 2u * k[c]) ? start[c][i >> 1] + ((i & 1u) ? CLOCK_HIGH_US : 0u)
                       : start[c][k[c]] + ((i & 1u) ? RESET_WIDTH_US : 0u);
            if (t != tmin)
                continue;
            if (i < 2u * k[c])
                pins = (i & 1u) ? (pins & (uint8_t)~PIN_CLOCK(c)) : (pins | PIN_CLOCK(c));
            else
                pins = (i & 1u) ? (pins & (uint8_t)~PIN_RESET(c)) : (pins | PIN_RESET(c));
            pos[c] = i + 1u;
        }
        tb->ev[n].tick = START_TICKS + tmin * TICKS_PER_US;
        tb->ev[n++].pins = pins;
    }
    tb->n = n;
}

/* Timer wrap = start of a new output period (its t = 0 is START_US later). */
ISR(TIMER1_COMPA_vect)
{
    uint16_t done = frame_us_cur;
    if (top_pending) {
        OCR1A = (uint16_t)(2u * frame_us_next - 1u);
        top_pending = 0;
    }
    frame_us_cur = frame_us_next;
    base_us += done;
    uint16_t rem = up_rem_us + done;
    while (rem >= 1000u) {
        rem -= 1000u;
        up_ms++;
    }
    up_rem_us = rem;

    uint8_t wd = out_watchdog;
    if (wd == WD_OK && (uint32_t)(base_us + START_US - out_last_frame_us) > out_watchdog_us) {
        wd = WD_TRIPPED;
        out_watchdog = wd;
        out_tripped_event = 1;
    }
    int8_t t = NO_TABLE;
    if (wd == WD_OK)
        t = out_last_limp ? NO_TABLE : out_latest;
    else if (wd == WD_TRIPPED)
        t = (out_failsafe == FS_HOLD) ? out_latest
          : (out_failsafe == FS_NEUTRAL) ? out_neutral : NO_TABLE;
    active = t;
    if (t != NO_TABLE) {
        const out_table_t *tb = &tables[(uint8_t)t];
        ev_next = tb->ev;
        ev_left = tb->n;
        OCR1B = tb->ev[0].tick - WAKE_TICKS;
        TIFR1 = _BV(OCF1B);
        out_pulsing = 1;
        out_output_frames++;
        led = LED_BIT_B;
    } else {
        ev_left = 0;
        out_pulsing = 0;
        led = 0;
        pins_idle();
    }
}

/* The period's edges: woken WAKE_TICKS early, spin to the exact tick, write all eight pins. */
ISR(TIMER1_COMPB_vect)
{
    uint8_t left = ev_left;
    if (!left)
        return;
    const out_event_t *e = ev_next;
    uint8_t l = led;
    for (;;) {
        uint16_t at = e->tick;
        uint8_t v = e->pins;
        while (TCNT1 < at)
            ;
        PORTD = (v & CLOCK_MASK_D) | PORTD_KEEP;
        PORTB = (v & RESET_MASK_B) | l;
        ++e;
        if (--left == 0)
            break;
        uint16_t nt = e->tick;
        if ((int16_t)(nt - TCNT1) > (int16_t)(WAKE_TICKS + WAKE_MARGIN)) {
            OCR1B = nt - WAKE_TICKS;
            break;
        }
    }
    ev_next = e;
    ev_left = left;
}
