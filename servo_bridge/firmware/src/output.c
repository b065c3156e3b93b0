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
    PORTD = (IDLE_PINS & PORTD_PINS) | PORTD_KEEP;
    PORTB = (IDLE_PINS & PORTB_PINS);
}

void out_init(uint16_t frame_us)
{
    pins_idle();
    DDRB |= PORTB_PINS | LED_BIT_B;
    DDRD |= PORTD_PINS;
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

/* One counter while its period's changes are generated: clock high/low per channel, then reset
 * high/low (section 6: edge j at p1 + ... + pj, reset at the sum). */
typedef struct {
    const uint16_t *p;        /* next pulse width */
    uint16_t t;               /* time of the next change (us from edge 0), 0xFFFF: none left */
    uint16_t start;           /* start of the current channel */
    uint8_t left;             /* channels not yet started */
    uint8_t phase;            /* next change: 0 clock high, 1 clock low, 2 reset high, 3 reset low */
    uint8_t clock, reset;     /* packed-pin bits */
} counter_gen_t;

#ifdef DIRECT_MODE
/* Direct build: every servo line rises at t = 0 and falls after its own pulse. Falls are issued in
 * order of pulse width; one closer than MIN_WRITE_GAP to the previous write is issued with it (at
 * most 1.5 us early). */
void out_build(int8_t idx, const uint16_t *pulses_us, const out_layout_t *layout)
{
    uint8_t n = 0, order[DIRECT_MAX_CHANNELS], pins = 0;
    for (uint8_t c = 0; c < layout->n_counters; c++)
        n += layout->counter_channels[c];
    for (uint8_t j = 0; j < n; j++) {          /* insertion sort of the channels by pulse */
        uint8_t i = j;
        while (i > 0 && pulses_us[order[i - 1]] > pulses_us[j]) {
            order[i] = order[i - 1];
            i--;
        }
        order[i] = j;
        pins |= PIN_DIRECT(j);
    }
    out_table_t *tb = &tables[(uint8_t)idx];
    out_event_t *e = tb->ev, *last = e;
    e->tick = START_TICKS;
    (e++)->pins = pins;
    for (uint8_t k = 0; k < n; k++) {
        uint8_t j = order[k];
        uint16_t tick = START_TICKS + pulses_us[j] * TICKS_PER_US;
        pins &= (uint8_t)~PIN_DIRECT(j);
        if ((uint16_t)(tick - last->tick) < MIN_WRITE_GAP) {
            last->pins = pins;
        } else {
            e->tick = tick;
            e->pins = pins;
            last = e++;
        }
    }
    tb->n = (uint8_t)(e - tb->ev);
}
#else
void out_build(int8_t idx, const uint16_t *pulses_us, const out_layout_t *layout)
{
    static const uint8_t clock_bit[MAX_COUNTERS] = {PIN_CLOCK(0), PIN_CLOCK(1), PIN_CLOCK(2), PIN_CLOCK(3)};
    static const uint8_t reset_bit[MAX_COUNTERS] = {PIN_RESET(0), PIN_RESET(1), PIN_RESET(2), PIN_RESET(3)};
    counter_gen_t gen[MAX_COUNTERS];
    out_table_t *tb = &tables[(uint8_t)idx];
    out_event_t *e = tb->ev;
    uint8_t nc = layout->n_counters, pins = ALL_RESETS;

    for (uint8_t c = 0; c < nc; c++) {
        counter_gen_t *g = &gen[c];
        g->p = pulses_us;
        pulses_us += layout->counter_channels[c];
        g->left = layout->counter_channels[c] - 1u;
        g->t = g->start = 0;                 /* clock edge 0 */
        g->phase = 0;
        g->clock = clock_bit[c];
        g->reset = reset_bit[c];
        pins &= (uint8_t)~g->reset;          /* counters in use leave reset before edge 0 */
    }
    e->tick = START_TICKS - PRE_US * TICKS_PER_US;
    e->pins = pins;
    out_event_t *last = e++;
    uint8_t last_critical = 1;

    /* Merge the counters' changes by time into pin writes. Rising CLOCK and RESET edges are
     * critical (they set the pulse widths); falling ones only need a minimum high time. The
     * compare ISR needs MIN_WRITE_GAP ticks between two writes, so: a falling edge within
     * SNAP_TICKS after a write joins it; a write holding only falling edges moves onto a rising
     * edge that follows it closely; a rising edge closer than MIN_WRITE_GAP to a previous rising
     * one (edges of different counters) is issued with it, at most 1.5 us early. */
    for (;;) {
        uint16_t tmin = 0xFFFF;
        for (uint8_t c = 0; c < nc; c++)
            if (gen[c].t < tmin)
                tmin = gen[c].t;
        if (tmin == 0xFFFF)
            break;
        uint16_t tick = START_TICKS + tmin * TICKS_PER_US;
        uint8_t critical = 0;
        for (counter_gen_t *g = gen; g < gen + nc; g++) {
            if (g->t != tmin)
                continue;
            switch (g->phase) {
            case 0:
                pins |= g->clock;
                critical = 1;
                g->t = g->start + CLOCK_HIGH_US;
                g->phase = 1;
                break;
            case 1:
                pins &= (uint8_t)~g->clock;
                g->start += *g->p++;
                g->t = g->start;
                if (g->left) {
                    g->left--;
                    g->phase = 0;
                } else {
                    g->phase = 2;
                }
                break;
            case 2:
                pins |= g->reset;
                critical = 1;
                g->t += RESET_WIDTH_US;
                g->phase = 3;
                break;
            default:
                pins &= (uint8_t)~g->reset;
                g->t = 0xFFFF;
                break;
            }
        }
        uint16_t gap = tick - last->tick;
        if (!critical && gap <= SNAP_TICKS) {
            last->pins = pins;
        } else if (critical && gap < MIN_WRITE_GAP) {
            if (!last_critical)
                last->tick = tick;
            last->pins = pins;
            last_critical = 1;
        } else {
            e->tick = tick;
            e->pins = pins;
            last = e++;
            last_critical = critical;
        }
    }
    tb->n = (uint8_t)(e - tb->ev);
}
#endif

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

/* The period's edges: woken WAKE_TICKS early, spin to the exact tick, write all eight pins.
 * The loop from one write to the next close one is kept short (about 25 cycles): the port values
 * are computed before the spin, and the distance to the next event comes from the table. */
ISR(TIMER1_COMPB_vect)
{
    uint8_t left = ev_left;
    if (!left)
        return;
    const out_event_t *e = ev_next;
    uint8_t l = led;
    uint16_t at = e->tick;
    for (;;) {
        uint8_t v = e->pins;
        uint8_t pb = (v & PORTB_PINS) | l, pd = (v & PORTD_PINS) | PORTD_KEEP;
        /* `at` is less than 128 ticks ahead: the low byte alone tells (5-cycle loop) */
        while ((int8_t)(TCNT1L - (uint8_t)at) < 0)
            ;
        PORTB = pb;                            /* counter 0 (the usual one) first */
        PORTD = pd;
        ++e;
        if (--left == 0)
            break;
        uint16_t nt = e->tick;
        if ((uint16_t)(nt - at) > WAKE_TICKS + WAKE_MARGIN &&
            (int16_t)(nt - TCNT1) > (int16_t)(WAKE_TICKS + WAKE_MARGIN)) {
            OCR1B = nt - WAKE_TICKS;
            break;
        }
        at = nt;
    }
    ev_next = e;
    ev_left = left;
}
