/*
 * Board and timing constants of the servo-bridge firmware (ATmega328P, 16 MHz, Arduino Uno/Nano).
 *
 * Pin map (docs/flashing.md):
 *   counter c (0..3) CLOCK (CD4017 pin 14) = PD(4+c) = Arduino D4, D5, D6, D7
 *   counter c (0..3) RESET (CD4017 pin 15) = PB(c)   = Arduino D8, D9, D10, D11
 *   status LED (on while pulses are generated) = PB5 = Arduino D13
 *   UART: PD0 = RX (D0), PD1 = TX (D1), 115200 8N1
 * One output event writes the clock nibble (PORTD 7..4) and the reset nibble (PORTB 3..0) together,
 * so one byte per event holds all eight output pins: bits 7..4 clocks 3..0, bits 3..0 resets 3..0.
 */
#ifndef BOARD_H
#define BOARD_H

#define CLOCK_MASK_D   0xF0u          /* PD4..PD7 */
#define RESET_MASK_B   0x0Fu          /* PB0..PB3 */
#define LED_BIT_B      (1u << 5)      /* PB5 */
#define PORTD_KEEP     0x01u          /* PD0 (RX) pull-up on; PD1 (TX) is driven by the UART */
#define PIN_CLOCK(c)   (0x10u << (c))
#define PIN_RESET(c)   (0x01u << (c))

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
