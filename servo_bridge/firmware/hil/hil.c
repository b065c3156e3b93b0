/*
 * Hardware-in-the-loop harness: runs the servo-bridge firmware ELF in simavr (ATmega328P, 16 MHz),
 * feeds its UART the host's bytes at their send times and records what comes out.
 *
 *   hil FIRMWARE.elf --schedule IN.txt --ms DURATION --pins PINS.csv --tx TX.csv [--rx RX.csv]
 *       [--baud 115200]
 *
 * IN.txt: one host write per line, "<t_us> <hex bytes>" (t_us: simulated microseconds since
 * power-up; lines in time order; '#' starts a comment). The bytes go onto the serial line one
 * byte time (10 bits at --baud) apart, a write that starts before the previous one ended waits
 * for it, exactly like a UART transmitter.
 * PINS.csv: "cycle,signal,value" for every change of the output pins, named by Arduino pin:
 * D4..D11 (PD4..PD7, PB0..PB3), D13 (PB5, LED) and D2 (spare); which pin is which counter's
 * CLOCK/RESET (or, in the direct build, which servo) is in src/board.h. Each signal's first row
 * is its level when first driven.
 * TX.csv / RX.csv: "cycle,byte" for each byte the MCU sent / was given.
 * cycle = CPU cycles since power-up (62.5 ns each at 16 MHz).
 */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_cycle_timers.h"
#include "avr_ioport.h"
#include "avr_uart.h"

#define F_CPU 16000000u

typedef struct {
    avr_cycle_count_t at;
    uint8_t byte;
} tx_byte_t;

static avr_t *avr;
static tx_byte_t *in_bytes;
static size_t n_in, cap_in, next_in;
static FILE *pins_f, *tx_f, *rx_f;
static avr_irq_t *uart_in;

static const struct { char port; int bit; const char *name; } SIGNALS[] = {
    {'D', 4, "D4"}, {'D', 5, "D5"}, {'D', 6, "D6"}, {'D', 7, "D7"},
    {'B', 0, "D8"}, {'B', 1, "D9"}, {'B', 2, "D10"}, {'B', 3, "D11"},
    {'B', 5, "D13"},
    {'D', 2, "D2"},       /* spare pin: a debug build may toggle it to time code sections */
};
#define N_SIGNALS (sizeof SIGNALS / sizeof SIGNALS[0])
static int level[N_SIGNALS];

static void die(const char *msg, const char *arg)
{
    fprintf(stderr, "hil: %s%s%s\n", msg, arg ? ": " : "", arg ? arg : "");
    exit(2);
}

static void push_byte(avr_cycle_count_t at, uint8_t b)
{
    if (n_in == cap_in) {
        cap_in = cap_in ? 2 * cap_in : 4096;
        in_bytes = realloc(in_bytes, cap_in * sizeof *in_bytes);
        if (!in_bytes)
            die("out of memory", NULL);
    }
    in_bytes[n_in].at = at;
    in_bytes[n_in++].byte = b;
}

/* Reads the schedule; the serial line sends one byte per 10 bit times. */
static void read_schedule(const char *path, double baud)
{
    FILE *f = fopen(path, "r");
    if (!f)
        die(strerror(errno), path);
    double byte_cycles = 10.0 * F_CPU / baud, line_free = 0.0, last_t = 0.0;
    char *line = NULL;
    size_t cap = 0;
    long lineno = 0;
    while (getline(&line, &cap, f) > 0) {
        lineno++;
        char *hash = strchr(line, '#');
        if (hash)
            *hash = 0;
        char *p = line, *end;
        double t_us = strtod(p, &end);
        if (end == p)
            continue;                                   /* blank or comment line */
        if (t_us < last_t) {
            fprintf(stderr, "hil: %s:%ld: times must not decrease\n", path, lineno);
            exit(2);
        }
        last_t = t_us;
        double at = t_us * (F_CPU / 1e6);
        if (at < line_free)
            at = line_free;
        for (p = end; *p;) {
            while (*p == ' ' || *p == '\t' || *p == '\n' || *p == '\r')
                p++;
            if (!*p)
                break;
            unsigned v;
            if (sscanf(p, "%2x", &v) != 1 || !p[1]) {
                fprintf(stderr, "hil: %s:%ld: bad hex byte\n", path, lineno);
                exit(2);
            }
            p += 2;
            push_byte((avr_cycle_count_t)(at + 0.5), (uint8_t)v);
            at += byte_cycles;
        }
        line_free = at;
    }
    free(line);
    fclose(f);
}

static avr_cycle_count_t inject(struct avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)param;
    (void)when;
    while (next_in < n_in && in_bytes[next_in].at <= a->cycle) {
        if (rx_f)
            fprintf(rx_f, "%llu,%u\n", (unsigned long long)a->cycle, in_bytes[next_in].byte);
        avr_raise_irq(uart_in, in_bytes[next_in].byte);
        next_in++;
    }
    return next_in < n_in ? in_bytes[next_in].at : 0;
}

static void on_pin(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    size_t i = (size_t)(uintptr_t)param;
    int v = value ? 1 : 0;
    if (v == level[i])
        return;
    level[i] = v;
    fprintf(pins_f, "%llu,%s,%d\n", (unsigned long long)avr->cycle, SIGNALS[i].name, v);
}

static void on_tx(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    fprintf(tx_f, "%llu,%u\n", (unsigned long long)avr->cycle, value & 0xFF);
}

/* simavr's default sleep callback waits in real time; run as fast as the host allows. */
static void no_sleep(avr_t *a, avr_cycle_count_t how_long)
{
    (void)a;
    (void)how_long;
}

static FILE *open_out(const char *path, const char *header)
{
    FILE *f = fopen(path, "w");
    if (!f)
        die(strerror(errno), path);
    setvbuf(f, NULL, _IOFBF, 1 << 20);
    fputs(header, f);
    return f;
}

int main(int argc, char **argv)
{
    const char *elf = NULL, *sched = NULL, *pins = NULL, *tx = NULL, *rx = NULL;
    double ms = 0, baud = 115200;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) {
            puts("usage: hil FIRMWARE.elf --schedule IN.txt --ms DURATION --pins PINS.csv "
                 "--tx TX.csv [--rx RX.csv] [--baud 115200]\n(see the comment at the top of hil.c)");
            return 0;
        }
        if (a[0] == '-' && i + 1 >= argc)
            die("missing value for", a);
        if (!strcmp(a, "--schedule")) sched = argv[++i];
        else if (!strcmp(a, "--pins")) pins = argv[++i];
        else if (!strcmp(a, "--tx")) tx = argv[++i];
        else if (!strcmp(a, "--rx")) rx = argv[++i];
        else if (!strcmp(a, "--ms")) ms = atof(argv[++i]);
        else if (!strcmp(a, "--baud")) baud = atof(argv[++i]);
        else if (a[0] == '-') die("unknown option", a);
        else elf = a;
    }
    if (!elf || !pins || !tx || ms <= 0)
        die("need FIRMWARE.elf, --pins, --tx and --ms > 0 (try --help)", NULL);
    if (sched)
        read_schedule(sched, baud);

    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(elf, &fw) != 0)
        die("cannot read firmware", elf);
    avr = avr_make_mcu_by_name("atmega328p");
    if (!avr)
        die("simavr has no atmega328p core", NULL);
    avr_init(avr);
    fw.frequency = F_CPU;
    avr_load_firmware(avr, &fw);
    avr->frequency = F_CPU;
    avr->sleep = no_sleep;

    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(AVR_UART_FLAG_POLL_SLEEP | AVR_UART_FLAG_STDIO);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);

    pins_f = open_out(pins, "cycle,signal,value\n");
    tx_f = open_out(tx, "cycle,byte\n");
    if (rx)
        rx_f = open_out(rx, "cycle,byte\n");
    for (size_t i = 0; i < N_SIGNALS; i++) {
        level[i] = -1;
        avr_irq_t *irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(SIGNALS[i].port), SIGNALS[i].bit);
        avr_irq_register_notify(irq, on_pin, (void *)(uintptr_t)i);
    }
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            on_tx, NULL);
    if (n_in)
        avr_cycle_timer_register(avr, in_bytes[0].at > avr->cycle ? in_bytes[0].at - avr->cycle : 1,
                                 inject, NULL);

    avr_cycle_count_t end = (avr_cycle_count_t)(ms * (F_CPU / 1000.0));
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    int state = cpu_Running;
    while (avr->cycle < end) {
        state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed)
            break;
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    double wall = (t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec);
    fclose(pins_f);
    fclose(tx_f);
    if (rx_f)
        fclose(rx_f);
    printf("hil: simulated %.3f s (%llu cycles) in %.2f s wall (%.1fx real time), "
           "%zu of %zu input bytes delivered, cpu state %d\n",
           avr->cycle / (double)F_CPU, (unsigned long long)avr->cycle, wall,
           avr->cycle / (double)F_CPU / (wall > 0 ? wall : 1e-9), next_in, n_in, state);
    if (state == cpu_Crashed) {
        fprintf(stderr, "hil: the firmware crashed at cycle %llu\n", (unsigned long long)avr->cycle);
        return 1;
    }
    return 0;
}
