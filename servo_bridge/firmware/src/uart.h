/* Interrupt-driven UART0, 115200 8N1 at 16 MHz (U2X0 = 1, UBRR0 = 16). */
#ifndef UART_H
#define UART_H
#include <stdint.h>

void uart_init(void);
/* Next received byte, or -1 when the receive ring is empty. */
int16_t uart_getc(void);
uint8_t uart_rx_pending(void);
/* Queues `len` bytes for sending; returns 0 (and queues nothing) when they do not fit. */
uint8_t uart_write(const uint8_t *data, uint8_t len);

#endif
