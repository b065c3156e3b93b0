/* CD4017 clock/reset generation from Timer1 (docs/serial_protocol.md sections 5 and 6). */
#ifndef OUTPUT_H
#define OUTPUT_H
#include <stdint.h>
#include "board.h"

enum { WD_WAITING = 0, WD_OK = 1, WD_TRIPPED = 2 };
enum { FS_HOLD = 0, FS_NEUTRAL = 1, FS_LIMP = 2 };
#define NO_TABLE (-1)

/* One output change: at timer tick `tick`, the eight output pins take the value `pins`
 * (bits 7..4 CLOCK of counters 3..0, bits 3..0 RESET of counters 3..0). */
typedef struct __attribute__((packed)) {
    uint16_t tick;
    uint8_t pins;
} out_event_t;

typedef struct {
    uint8_t n;
    out_event_t ev[MAX_EVENTS];
} out_table_t;

/* Counter layout used to build tables (main loop only). */
typedef struct {
    uint8_t n_counters;
    uint8_t counter_channels[MAX_COUNTERS];
} out_layout_t;

/* State shared between the main loop and the timer ISRs. */
extern volatile uint8_t out_watchdog;        /* WD_* */
extern volatile uint8_t out_failsafe;        /* FS_* (FS_LIMP before any CONFIG) */
extern volatile uint32_t out_watchdog_us;    /* trip after this long without an accepted FRAME */
extern volatile uint32_t out_last_frame_us;  /* out_now_us() when the last FRAME was accepted */
extern volatile int8_t out_latest;           /* table of the newest accepted non-LIMP FRAME */
extern volatile int8_t out_neutral;          /* table of CONFIG neutral_us[] */
extern volatile uint8_t out_last_limp;       /* the newest accepted FRAME had LIMP */
extern volatile uint8_t out_pulsing;         /* pulses are generated in the current period */
extern volatile uint32_t out_output_frames;  /* periods with pulses since boot */
extern volatile uint8_t out_tripped_event;   /* set by the ISR when the watchdog trips */

void out_init(uint16_t frame_us);
/* Microseconds since boot on the output timer (wraps after 71 min; use differences). */
uint32_t out_now_us(void);
uint32_t out_uptime_ms(void);
/* A table that is neither playing nor published, for the main loop to build into. */
int8_t out_free_table(void);
/* Builds the period's event list for `pulses_us` (already validated) into table `idx`. */
void out_build(int8_t idx, const uint16_t *pulses_us, const out_layout_t *layout);
/* Output period length for the periods after the next timer wrap. */
void out_set_frame_us(uint16_t frame_us);

#endif
