/*
 * Board and timing constants of the servo-bridge firmware (ATmega328P, 16 MHz, Arduino Uno/Nano).
 *
 * Pin map (docs/wiring.md section 1; counters 3 and 4 added here):
 *   counter 0 (joints 1..)  CLOCK PB1 = D9,  RESET PB2 = D10
 *   counter 1               CLOCK PD6 = D6,  RESET PD7 = D7
 *   counter 2               CLOCK PD4 = D4,  RESET PD5 = D5
 *   counter 3               CLOCK PB0 = D8,  RESET PB3 = D11
 *   status LED (on while pulses are generated) PB5 = D13; UART PD0 = RX (D0), PD1 = TX (D1)
 * All eight output pins are PB0..PB3 and PD4..PD7, so one byte holds them all ("packed pins":
 * bits 3..0 = PORTB 3..0, bits 7..4 = PORTD 7..4) and one output event writes both ports.
 */
#ifndef BOARD_H
#define BOARD_H
#include <stdint.h>

#define PORTB_PINS     0x0Fu          /* PB0..PB3 */
#define PORTD_PINS     0xF0u          /* PD4..PD7 */
#define LED_BIT_B      (1u << 5)      /* PB5 */
#define PORTD_KEEP     0x01u          /* PD0 (RX) pull-up on; PD1 (TX) is driven by the UART */
/* packed-pin bit of counter c's CLOCK and RESET line */
#define PIN_CLOCK(c)   ((uint8_t)((0x01104002uL >> (8u * (c))) & 0xFFu))  /* 02 40 10 01 */
#define PIN_RESET(c)   ((uint8_t)((0x08208004uL >> (8u * (c))) & 0xFFu))  /* 04 80 20 08 */
#define ALL_CLOCKS     0x53u          /* PB0, PB1, PD4, PD6 */
#define ALL_RESETS     0xACu          /* PB2, PB3, PD5, PD7 */

/* Direct build (make direct, -DDIRECT_MODE): no counters, servo j (0-based) has its own pin
 * D(4 + j), D4..D11; all pulses start together at t = 0. At most 8 servos. */
#ifdef DIRECT_MODE
#define DIRECT_MAX_CHANNELS 8u
#define PIN_DIRECT(j)  ((uint8_t)((j) < 4u ? (0x10u << (j)) : (0x01u << ((j) - 4u))))
#define IDLE_PINS      0x00u          /* no pulses: every servo line low */
#else
#define IDLE_PINS      ALL_RESETS     /* no pulses: clocks low, every counter held in reset */
#endif

/* Timer1: prescaler 8 -> 0.5 us per tick, CTC (mode 4, TOP = OCR1A = 2 * frame_us - 1). */
#define TICKS_PER_US   2u
/* The period's t = 0 (clock edge 0) lies this far after the timer wraps, so the wrap ISR (period
 * bookkeeping, watchdog, table switch) is finished long before the first edge. */
#define START_US       100u
#define START_TICKS    (START_US * TICKS_PER_US)
/* RESET lines are released this long before clock edge 0 (needed after a period without pulses,
 * when RESET was held high; a no-op otherwise). CD4017 reset removal time is < 1 us at 5 V. */
#define PRE_US         10u
/* docs/serial_protocol.md section 6 */
#define CLOCK_HIGH_US  5u
#define RESET_WIDTH_US 10u
/* The compare ISR wakes this early and spins on TCNT1 to the exact tick, so other interrupts
 * (UART RX/TX, at most a few us) add no jitter to the edges. */
#define WAKE_TICKS     32u            /* 16 us */
#define WAKE_MARGIN    8u             /* 4 us: closer events are issued in the same ISR run */
#define MIN_WRITE_GAP  4u             /* 2 us: the ISR's write-to-write time is 31 cycles */
#define SNAP_TICKS     6u             /* 3 us: a falling edge this close to a write joins it */

/* Implementation limits (rejected as invalid content; the protocol allows wider values). */
#define FRAME_US_MIN   2000u          /* output period range the 16-bit timer covers at 0.5 us */
#define FRAME_US_MAX   32000u
#define MIN_PULSE_US   20u            /* > CLOCK_HIGH_US with margin: edges of a channel stay ordered */
#define MIN_TAIL_US    200u           /* quiet gap >= START_US + RESET_WIDTH_US + wake margin */

#define MAX_CHANNELS   36u
#define MAX_COUNTERS   4u
#define MAX_PER_COUNTER 9u
#define MAX_EVENTS     (1u + 2u * MAX_CHANNELS + 2u * MAX_COUNTERS)
#define N_TABLES       4u             /* playing, latest FRAME (= HOLD), NEUTRAL, being built */

#endif
